"""`wblc-hil deploy keys DIR [--deployment NAME|FILE]`: the keys of a deployment's processes.

Makes a CA and one certificate + key per process of the deployment (and for the launcher
and the `user` tool): `DIR/<process>/{ca.pem,cert.pem,key.pem}` is what that process is
handed (`wblc-hil run PROCESS --identity DIR/PROCESS`), `DIR/ca/ca.key` signs more later
and stays with whoever administers the robot. Set `security: {mode: mtls, keys: DIR}` in the
deployment to use them (services.runtime.security).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    k = sub.add_parser("keys", help="a CA and one certificate per process of a deployment")
    k.add_argument("dir", help="output directory (must not exist yet, or be empty)")
    k.add_argument("--deployment", default=None, help="deployment name or YAML (one-host)")
    k.add_argument("--days", type=int, default=365, help="certificate validity, days")


def run(args: argparse.Namespace) -> int:
    from wblc_hil.services.config.deployment import load_deployment
    from wblc_hil.services.runtime.security import identities_of, make_keys

    out = Path(args.dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        print(f"wblc-hil deploy keys: {out} exists and is not an empty directory", file=sys.stderr)
        return 2
    if args.days < 1:
        print("wblc-hil deploy keys: --days must be at least 1", file=sys.stderr)
        return 2
    dep = load_deployment(args.deployment)
    names = identities_of(dep.processes)
    make_keys(out, names, days=args.days)
    print(f"keys for {', '.join(names)} in {out}/ (CA key: {out}/ca/ca.key, keep it private)")
    return 0
