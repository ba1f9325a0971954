"""Single-threaded BLAS for the control loop.

The WBLC's matrices are at most 24 x 24; OpenBLAS's thread hand-off costs more than the
arithmetic (a 3 x 12 pseudo-inverse took 32 us with threads, 15 us without, on this machine),
and the control process shares its cores with the rest of the stack. numpy's bundled
OpenBLAS exposes its thread setter; we call it through ctypes (threadpoolctl does the same).
"""

from __future__ import annotations

import ctypes

_SETTERS = (
    "scipy_openblas_set_num_threads64_",
    "openblas_set_num_threads64_",
    "openblas_set_num_threads",
)


def limit_blas_threads(n: int = 1) -> bool:
    """Set every loaded OpenBLAS to `n` threads. Returns False if none was found (no effect)."""
    import numpy  # noqa: F401 - make sure numpy's BLAS is loaded

    try:
        with open("/proc/self/maps") as f:
            libs = {ln.split()[-1] for ln in f if "openblas" in ln.lower() and "/" in ln}
    except OSError:
        return False
    done = False
    for path in sorted(libs):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _SETTERS:
            fn = getattr(lib, name, None)
            if fn is not None:
                fn(ctypes.c_int(n))
                done = True
                break
    return done
