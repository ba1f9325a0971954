"""Config files: where the shipped ones live, reading YAML, and errors that name the file.

The shipped configs are package data of `wblc_hil.configs` (the repository's `configs/`),
found through importlib.resources, so an installed wheel finds them from any directory.
Every `--robot/--scenario/--deployment/--can` takes a shipped name or a path to a file.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError


class ConfigError(ValueError):
    """A config file broke a rule. The message names the file, the key and the rule."""


def _config_dir() -> Path:
    root = files("wblc_hil.configs")
    if not isinstance(root, Path):  # a zipped install: the YAML files are not on disk
        raise RuntimeError(f"wblc_hil.configs is not a directory on disk ({root!r})")
    return root


CONFIG_DIR = _config_dir()
KINDS = ("robots", "scenarios", "deployments", "protocol")


def shipped(kind: str) -> Path:
    """The folder of one kind of shipped config."""
    if kind not in KINDS:
        raise ValueError(f"no shipped config kind {kind!r} (one of {KINDS})")
    return CONFIG_DIR / kind


def find_config(kind: str, name_or_path: str | Path, what: str | None = None) -> Path:
    """A YAML path as given, or the shipped `<kind>/<name>.yaml`; ConfigError naming what is
    known otherwise. `what`: the word for the error message (default: kind, singular)."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    folder = shipped(kind)
    candidate = folder / f"{p}.yaml"
    if not candidate.exists():
        known = sorted(q.stem for q in folder.glob("*.yaml"))
        what = what or kind.rstrip("s")
        raise ConfigError(f"unknown {what} '{p}': not a file and not one of {known}")
    return candidate


class _UniqueKeyLoader(yaml.SafeLoader):
    """YAML loader that refuses duplicate keys instead of silently keeping the last one."""


def _construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode, deep: bool = False):
    seen: dict[Any, int] = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key '{key}'", key_node.start_mark
            )
        seen[key] = 1
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def read_yaml(path: Path) -> dict[str, Any]:
    """Read a YAML mapping, with file and line in any syntax or duplicate-key error."""
    try:
        data = yaml.load(path.read_text(), Loader=_UniqueKeyLoader)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a YAML file") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: invalid YAML: {e}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    return data


def format_validation_error(path: Path, err: ValidationError) -> str:
    """One line per broken rule: file: dotted.key: rule (got value)."""
    lines = []
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"]) or "<top>"
        rule = e["msg"]
        if e["type"] == "extra_forbidden":
            rule = "unknown key"
        got = e.get("input")
        shown = "" if isinstance(got, dict) else f" (got {got!r})"
        lines.append(f"{path}: {key}: {rule}{shown}")
    return "\n".join(lines)
