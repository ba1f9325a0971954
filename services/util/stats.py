"""Latency statistics and benchmark output shared by every benchmark."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np


def percentiles_us(samples_s) -> dict[str, float]:
    """p50/p99/max (and mean, count) of durations in seconds, reported in microseconds."""
    a = np.asarray(samples_s, dtype=float) * 1e6
    if a.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "mean": float(a.mean()),
        "n": int(a.size),
    }


def pct(x) -> dict[str, float | None]:
    """p50 / p99 / max of a sample, None for an empty one. Nearest-rank percentiles (each is a
    value of the sample), NaN and inf dropped: the run summary and the review use these."""
    a = np.asarray(x, dtype=float).ravel()
    a = a[np.isfinite(a)]
    if not a.size:
        return {"p50": None, "p99": None, "max": None}
    return {
        "p50": float(np.percentile(a, 50, method="nearest")),
        "p99": float(np.percentile(a, 99, method="nearest")),
        "max": float(a.max()),
    }


def format_us(name: str, s: dict[str, float]) -> str:
    return f"{name:<40s} p50 {s['p50']:9.1f} us   p99 {s['p99']:9.1f} us   max {s['max']:9.1f} us"


def write_result(result: dict[str, Any], out: str | None, as_json: bool, default_name: str) -> Path:
    """Write the JSON result to `out` (or bench-results/<default_name>.json); echo if asked."""
    path = Path(out) if out else Path("bench-results") / f"{default_name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))
    if as_json:
        json.dump(result, sys.stdout, indent=2)
        print()
    else:
        print(f"wrote {path}")
    return path
