"""The project's one YAML reader, for every file (scenarios, suites, catalogues, rig and backend
configs) and every datagram header (Tac3D) it parses.

Every input is untrusted, so parsing is bounded before anything is built:

* size: a file is read through a capped read (``MAX_FILE_BYTES``), a text is refused above its cap;
* shape: aliases are refused (an "alias bomb" of nested anchors expands a kilobyte into gigabytes),
  and so are documents nested deeper than ``max_depth`` or with more than ``max_nodes`` nodes; the
  check runs on the parser's event stream, which is iterative, so nothing is composed or built
  before the document passed it;
* errors are one line, name the source and never render an unbounded value.

Scalars resolve as in YAML 1.1 (PyYAML's safe schema), plus the YAML 1.2 float forms without a dot
(``1e9``, ``2E-3``), which YAML 1.1 leaves as strings although every config writer means a number.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

from twin.errors import TwinConfigError, brief

__all__ = [
    "MAX_FILE_BYTES",
    "apply_overrides",
    "list_named",
    "load_named",
    "parse_yaml",
    "read_mapping",
    "read_yaml",
    "resolve_named",
    "scan_yaml",
]

T = TypeVar("T")

#: the largest YAML file the project reads (the packaged ones are a few kB)
MAX_FILE_BYTES = 1 << 20
#: nesting depth (mappings and sequences) a config file may have; the deepest packaged one has 4
MAX_DEPTH = 32
#: scalars, mappings and sequences a config file may hold
MAX_NODES = 200_000

try:  # libyaml's parser is about 10x faster than the pure-Python one
    _BaseLoader: Any = yaml.CSafeLoader
except AttributeError:  # pragma: no cover - depends on how PyYAML was built
    _BaseLoader = yaml.SafeLoader


class _Loader(_BaseLoader):
    """PyYAML's safe loader with YAML 1.2's dot-less float forms."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)

#: the events that open a node, and the kind of node each opens
_KIND = {yaml.ScalarEvent: "scalar", yaml.MappingStartEvent: "mapping", yaml.SequenceStartEvent: "sequence"}
_NODE_EVENTS = tuple(_KIND)


def _problem(e: BaseException) -> str:
    """One line for a parse error: the problem and where (line, column), no source snippet."""
    if isinstance(e, yaml.MarkedYAMLError):
        what = e.problem or e.context or type(e).__name__
        mark = e.problem_mark or e.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        text = f"{what}{where}"
    else:
        text = f"{type(e).__name__}: {e}"
    return brief(" ".join(text.split()), limit=160, quote=False)


def parse_yaml(
    text: str | bytes,
    source: str,
    *,
    max_bytes: int = MAX_FILE_BYTES,
    max_depth: int = MAX_DEPTH,
    max_nodes: int = MAX_NODES,
) -> Any:
    """The value of one YAML document in ``text`` (bytes must be UTF-8); ``source`` names it in errors.

    Raises :class:`TwinConfigError` (one line) for text over ``max_bytes``, an alias, nesting deeper than
    ``max_depth``, more than ``max_nodes`` nodes, more than one document, or anything PyYAML refuses.
    """
    if len(text) > max_bytes:
        raise TwinConfigError(f"{source} is larger than {max_bytes} bytes")
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as e:
            raise TwinConfigError(f"{source} is not UTF-8 text (byte {e.start})") from None
    if "\x00" in text:
        raise TwinConfigError(f"{source} is not text (it holds a NUL byte)")
    try:
        _scan(text, source, max_depth=max_depth, max_nodes=max_nodes)
        return yaml.load(text, Loader=_Loader)  # a safe loader, on a document that passed the checks
    except TwinConfigError:
        raise
    except (yaml.YAMLError, ValueError, TypeError, OverflowError, RecursionError) as e:
        # ValueError: e.g. an int over Python's 4300-digit limit; TypeError: an unhashable mapping key
        raise TwinConfigError(f"{source} is not valid YAML: {_problem(e)}") from None


def scan_yaml(text: str, source: str, *, max_bytes: int, max_depth: int, max_nodes: int) -> dict[str, str]:
    """The checks of :func:`parse_yaml` without building the document (about a third of its
    cost): for a screen that only needs to know the document is bounded. Returns the kind
    (``scalar``, ``mapping`` or ``sequence``) of each top-level value whose key is a plain
    scalar."""
    if len(text) > max_bytes:
        raise TwinConfigError(f"{source} is larger than {max_bytes} bytes")
    try:
        return _scan(text, source, max_depth=max_depth, max_nodes=max_nodes)
    except TwinConfigError:
        raise
    except (yaml.YAMLError, ValueError) as e:
        raise TwinConfigError(f"{source} is not valid YAML: {_problem(e)}") from None


def _scan(text: str, source: str, *, max_depth: int, max_nodes: int) -> dict[str, str]:
    """Walk the event stream: refuse aliases, more than one document, nesting deeper than
    ``max_depth`` and more than ``max_nodes`` nodes; collect the top-level values' kinds."""
    depth = nodes = documents = 0
    kinds: dict[str, str] = {}
    key: str | None = None  # a top-level key waiting for its value
    expect_key = True
    for event in yaml.parse(text, Loader=_Loader):
        if isinstance(event, yaml.AliasEvent):
            raise TwinConfigError(f"{source}: YAML aliases (*name) are not accepted")
        if isinstance(event, _NODE_EVENTS):
            nodes += 1
            if nodes > max_nodes:
                raise TwinConfigError(f"{source}: more than {max_nodes} YAML nodes")
            if depth == 1:  # a key or a value of the top-level mapping
                if expect_key:
                    key = event.value if isinstance(event, yaml.ScalarEvent) else None
                elif key is not None:
                    kinds[key] = _KIND[type(event)]
                expect_key = not expect_key
        if isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > max_depth:
                raise TwinConfigError(f"{source}: YAML nested deeper than {max_depth} levels")
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1
        elif isinstance(event, yaml.DocumentStartEvent):
            documents += 1
            if documents > 1:
                raise TwinConfigError(f"{source}: more than one YAML document")
    return kinds


def read_yaml(path: str | Path, kind: str) -> Any:
    """The parsed YAML of the file at ``path``; every failure (missing, a directory, too large, not text,
    bad YAML) is a one-line TwinConfigError naming ``kind`` and the path."""
    p = Path(path)
    source = f"{kind} {brief(str(p))}"
    try:
        with p.open("rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise TwinConfigError(f"{source} not found") from None
    except IsADirectoryError:
        raise TwinConfigError(f"{source} is a directory, not a YAML file") from None
    except OSError as e:
        raise TwinConfigError(f"{source} cannot be read: {e.strerror or type(e).__name__}") from None
    return parse_yaml(data, source)


def read_mapping(path: str | Path, kind: str) -> dict[str, Any]:
    """A YAML file that must hold a mapping (an empty file is an empty mapping)."""
    raw = read_yaml(Path(path), kind)
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise TwinConfigError(
            f"{kind} {brief(str(path))} must hold a mapping, got {type(raw).__name__}"
        )
    return raw


def list_named(directory: Path) -> list[str]:
    """Names (stems) of the YAML files packaged in ``directory``."""
    return sorted(p.stem for p in directory.glob("*.yaml"))


def resolve_named(name_or_path: str | Path, directory: Path, kind: str) -> Path:
    """``directory/<name>.yaml`` for a packaged name, else the path itself; an unknown name is a
    TwinConfigError listing the known ones."""
    text = str(name_or_path)
    if not text or "\x00" in text or len(text) > 4096:
        raise TwinConfigError(f"{kind}: not a name or a path: {brief(text)}")
    p = Path(text)
    if p.suffix not in (".yaml", ".yml") and not _exists(p):
        p = directory / f"{text}.yaml"
        if not _exists(p):
            raise TwinConfigError(
                f"unknown {kind} {brief(str(name_or_path))}; known: {', '.join(list_named(directory))} "
                "(or a path to a YAML file)"
            )
    return p


def _exists(p: Path) -> bool:
    try:
        return p.exists()
    except OSError:  # a name too long for the file system
        return False


def apply_overrides(raw: Any, overrides: Sequence[tuple[str, Any]], kind: str) -> Any:
    """``raw`` (a mapping read from YAML) with each ``(dotted.key.path, value)`` set, creating mappings on
    the way (a number in the path indexes a list: ``steps.2.duration_s``). One-line
    :class:`~twin.errors.TwinConfigError` for a path through something that is neither."""
    if not overrides:
        return raw
    out = copy.deepcopy(raw)
    for key, value in overrides:
        parts = key.split(".")
        node = out
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            where = ".".join(parts[: i + 1])
            if isinstance(node, dict):
                if last:
                    node[part] = value
                else:
                    node = node.setdefault(part, {})
            elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
                if last:
                    node[int(part)] = value
                else:
                    node = node[int(part)]
            else:
                raise TwinConfigError(
                    f"--set {brief(key, quote=False)}: the {kind} has no {brief(where, quote=False)} to set"
                )
    return out


def load_named(
    name_or_path: str | Path,
    directory: Path,
    kind: str,
    parse: Callable[..., T],
    overrides: Sequence[tuple[str, Any]] = (),
) -> T:
    """A packaged file (``directory/<name>.yaml``) by name, or a YAML file by path, with ``overrides``
    (:func:`apply_overrides`) applied before it is parsed by ``parse(raw, source=path)`` (so they are
    checked as the file is); errors name the file, unknown names list the known ones."""
    p = resolve_named(name_or_path, directory, kind)
    raw = apply_overrides(read_yaml(p, f"{kind} file"), overrides, kind)
    try:
        return parse(raw, source=str(p))
    except TwinConfigError as e:
        raise TwinConfigError(f"{brief(p.name, quote=False)}: {e}") from None
