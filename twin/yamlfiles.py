"""Loading the project's YAML files (scenarios, suites, catalogues) with errors that say which
file and what went wrong."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import yaml

from twin.errors import TwinConfigError

__all__ = ["list_named", "load_named", "read_mapping", "read_yaml", "resolve_named"]

T = TypeVar("T")


def read_yaml(path: Path, kind: str) -> Any:
    """The parsed YAML of ``path``; a missing file or bad YAML is a TwinConfigError naming ``kind``."""
    try:
        return yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise TwinConfigError(f"{kind} {str(path)!r} not found") from None
    except yaml.YAMLError as e:
        raise TwinConfigError(f"{kind} {str(path)!r} is not valid YAML: {e}") from None


def read_mapping(path: str | Path, kind: str) -> dict[str, Any]:
    """A YAML file that must hold a mapping (an empty file is an empty mapping)."""
    raw = read_yaml(Path(path), kind) or {}
    if not isinstance(raw, dict):
        raise TwinConfigError(f"{kind} {str(path)!r} must hold a mapping, got {type(raw).__name__}")
    return raw


def list_named(directory: Path) -> list[str]:
    """Names (stems) of the YAML files packaged in ``directory``."""
    return sorted(p.stem for p in directory.glob("*.yaml"))


def resolve_named(name_or_path: str | Path, directory: Path, kind: str) -> Path:
    """``directory/<name>.yaml`` for a packaged name, else the path itself; an unknown name is a
    TwinConfigError listing the known ones."""
    p = Path(name_or_path)
    if p.suffix not in (".yaml", ".yml") and not p.exists():
        p = directory / f"{name_or_path}.yaml"
        if not p.exists():
            raise TwinConfigError(
                f"unknown {kind} {str(name_or_path)!r}; known: {', '.join(list_named(directory))} "
                "(or a path to a YAML file)"
            )
    return p


def load_named(name_or_path: str | Path, directory: Path, kind: str, parse: Callable[..., T]) -> T:
    """A packaged file (``directory/<name>.yaml``) by name, or a YAML file by path, parsed by
    ``parse(raw, source=path)``; errors name the file, unknown names list the known ones."""
    p = resolve_named(name_or_path, directory, kind)
    raw = read_yaml(p, f"{kind} file")
    try:
        return parse(raw, source=str(p))
    except TwinConfigError as e:
        raise TwinConfigError(f"{p.name}: {e}") from None
