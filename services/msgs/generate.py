"""Regenerate `wblc_pb2.py` from `wblc.proto` (needs grpcio-tools, a dev/test dependency only).

The generated module is committed so running the stack needs only the protobuf runtime;
tests/services/test_msgs.py regenerates into a temp dir and fails if the committed file differs.
Usage: `python -m wblc_hil.services.msgs.generate [OUT_DIR]`.
"""

from __future__ import annotations

import sys
from pathlib import Path

MSGS_DIR = Path(__file__).resolve().parent
PROTO = MSGS_DIR / "wblc.proto"


def generate(out_dir: Path = MSGS_DIR) -> Path:
    """Run protoc (from grpcio-tools) on wblc.proto; return the generated file's path."""
    try:
        from grpc_tools import protoc
    except ImportError as e:  # a clear hint instead of a bare ImportError
        raise RuntimeError(
            "regenerating the messages needs grpcio-tools: pip install grpcio-tools"
        ) from e
    out_dir.mkdir(parents=True, exist_ok=True)
    rc = protoc.main(
        ["grpc_tools.protoc", f"-I{MSGS_DIR}", f"--python_out={out_dir}", str(PROTO.name)]
    )
    if rc != 0:
        raise RuntimeError(f"protoc failed with exit code {rc} on {PROTO}")
    return out_dir / "wblc_pb2.py"


if __name__ == "__main__":
    print(generate(Path(sys.argv[1]) if len(sys.argv) > 1 else MSGS_DIR))
