"""The layout is the architecture: one import root, the math free of I/O, files that fit.

- Every package of the tree is installed under `wblc_hil` (pyproject's list is the tree).
- The math (wbc, planner, estimator, robot: everything but each folder's `service.py`, the
  process shell) never imports, directly or through another module of ours, zenoh, python-can,
  mcap or the transport. Checked on the source (every `import`, also inside functions), so
  a lazy import inside a function counts too.
- No source file is over 600 lines.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]
ROOTS = {"services": "wblc_hil.services", "bridge": "wblc_hil.bridge"}
ROOTS |= {"firmware_sim": "wblc_hil.firmware_sim", "configs": "wblc_hil.configs"}
MATH_PACKAGES = ("services/wbc", "services/planner", "services/estimator", "services/robot")
SHELLS = ("service.py",)  # each domain folder's process shell (it wires the math to I/O)
FORBIDDEN = ("zenoh", "can", "mcap", "mcap_protobuf", "wblc_hil.services.runtime")
MAX_LINES = 600


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([ROOTS[parts[0]], *parts[1:]])


def source_modules() -> dict[str, Path]:
    out = {}
    for top in ROOTS:
        for p in (ROOT / top).rglob("*.py"):
            if "__pycache__" not in p.parts:
                out[module_name(p)] = p
    return out


def imports_of(path: Path, name: str) -> set[str]:
    """Every module `path` imports (absolute names; relative imports resolved)."""
    tree = ast.parse(path.read_text())
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)  # `from pkg import module`
    return out


def forbidden_chains(mods: dict[str, Path], start: str) -> list[list[str]]:
    """Import chains from `start` to a forbidden module, through modules of ours."""
    chains, seen, stack = [], {start}, [[start]]
    while stack:
        chain = stack.pop()
        for imp in sorted(imports_of(mods[chain[-1]], chain[-1])):
            if any(imp == f or imp.startswith(f + ".") for f in FORBIDDEN):
                chains.append([*chain, imp])
            elif imp in mods and imp not in seen:
                seen.add(imp)
                stack.append([*chain, imp])
    return chains


def math_modules(mods: dict[str, Path]) -> list[str]:
    return sorted(
        n
        for n, p in mods.items()
        if any(p.is_relative_to(ROOT / m) for m in MATH_PACKAGES) and p.name not in SHELLS
    )


def test_the_math_imports_no_io():
    mods = source_modules()
    found = math_modules(mods)
    assert {"wblc_hil.services.wbc.dynwbc", "wblc_hil.services.planner.tvr"} <= set(found)
    assert "wblc_hil.services.estimator.base" in found
    bad = {m: c for m in found if (c := forbidden_chains(mods, m))}
    assert not bad, "math modules reach I/O:\n" + "\n".join(
        " -> ".join(c) for chains in bad.values() for c in chains
    )


def test_the_check_catches_a_math_module_that_imports_zenoh(tmp_path):
    """The same check, on a copy of the planner with one math module importing zenoh."""
    mods = source_modules()
    tvr = mods["wblc_hil.services.planner.tvr"]
    bad = tmp_path / "tvr.py"
    bad.write_text(tvr.read_text() + "\n\ndef _late():\n    import zenoh  # noqa\n")
    mods = {**mods, "wblc_hil.services.planner.tvr": bad}
    chains = forbidden_chains(mods, "wblc_hil.services.planner.state_machine")
    assert [
        "wblc_hil.services.planner.state_machine",
        "wblc_hil.services.planner.tvr",
        "zenoh",
    ] in [c[:1] + c[-2:] for c in chains], chains


def test_installed_packages_are_the_tree():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    tree = {
        module_name(p.parent / "__init__.py")
        for top in ROOTS
        for p in (ROOT / top).rglob("__init__.py")
        if "__pycache__" not in p.parts
    }
    assert listed == tree, f"missing from pyproject: {tree - listed}; extra: {listed - tree}"
    assert cfg["package-dir"] == {v: k for k, v in ROOTS.items()}


@pytest.mark.parametrize("top", sorted(ROOTS))
def test_no_source_file_over_600_lines(top):
    long = {
        str(p.relative_to(ROOT)): n
        for p in (ROOT / top).rglob("*.py")
        if not p.name.endswith("_pb2.py") and (n := len(p.read_text().splitlines())) > MAX_LINES
    }
    assert not long, long
