"""`wblc-hil bench TARGET`: dispatch to each area's benchmark module.

Every benchmark prints p50/p99/max and writes JSON (`--out`, default bench-results/).
"""

from __future__ import annotations

import argparse
import importlib

TARGETS = {
    "plant": "wblc_hil.services.bench.plant",
    "can": "wblc_hil.services.bench.can",
    "wblc": "wblc_hil.services.bench.wblc",
    "stack": "wblc_hil.services.bench.stack",
    "estimator": "wblc_hil.services.bench.estimator",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("target", choices=sorted(TARGETS))
    p.add_argument("rest", nargs=argparse.REMAINDER, help="arguments of the target benchmark")


def run(args: argparse.Namespace) -> int:
    mod = importlib.import_module(TARGETS[args.target])
    p = argparse.ArgumentParser(prog=f"wblc-hil bench {args.target}")
    mod.add_arguments(p)
    return int(mod.run(p.parse_args(args.rest)) or 0)
