"""Argument types and the parser class of every ``python -m twin`` subcommand.

Every value on a command line is checked when it is parsed, before anything starts or moves:
numbers are finite and in range, ports are ports, and output paths are writable (their folder is
created) so that a run's results are never lost to a typo found only after the run. A bad value
is one line on stderr (``python -m twin: error: ...``) and exit code 2.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from twin.errors import TwinConfigError, brief
from twin.validate import MAX_DURATION_S, MAX_SEED
from twin.yamlfiles import parse_yaml

__all__ = [
    "OneLineParser",
    "duration_s",
    "int_in",
    "output_dir",
    "output_file",
    "override",
    "port",
    "seed",
]


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (the usage is one ``--help`` away)."""

    def error(self, message: str) -> NoReturn:
        text = " ".join(message.split())
        sys.stderr.write(f"{self.prog}: error: {brief(text, limit=300, quote=False)} (see --help)\n")
        sys.exit(2)


def _float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {brief(text)}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {brief(text)}")
    return v


def _int(text: str) -> int:
    try:
        return int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {brief(text)}") from None


def duration_s(text: str) -> float:
    """A run length in s: finite, > 0 and at most a day."""
    v = _float(text)
    if not 0.0 < v <= MAX_DURATION_S:
        raise argparse.ArgumentTypeError(f"must be in (0, {MAX_DURATION_S:g}] s, got {brief(text)}")
    return v


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """An int in ``lo..hi``."""

    def parse(text: str) -> int:
        v = _int(text)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer in {lo}..{hi}, got {brief(text)}")
        return v

    parse.__name__ = f"int in {lo}..{hi}"
    return parse


def seed(text: str) -> int:
    """A random seed: an int in 0..2**32-1."""
    return int_in(0, MAX_SEED)(text)


def port(text: str) -> int:
    """A TCP/UDP port to listen on: 0 (any free one) to 65535."""
    return int_in(0, 65535)(text)


def _writable_dir(d: Path, what: str) -> None:
    try:
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=d, prefix=".write-check-"):
            pass
    except OSError as e:
        raise argparse.ArgumentTypeError(
            f"{what} {brief(str(d))} is not a writable folder ({e.strerror or type(e).__name__})"
        ) from None


def output_file(text: str) -> Path:
    """A file the run will write: not a folder, in a folder that exists (created here) and is writable."""
    if not text or "\x00" in text:
        raise argparse.ArgumentTypeError(f"not a file path: {brief(text)}")
    p = Path(text)
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{brief(text)} is a folder, not a file")
    _writable_dir(p.parent if str(p.parent) else Path("."), "the folder of")
    if p.exists():
        try:
            with p.open("ab"):
                pass
        except OSError as e:
            raise argparse.ArgumentTypeError(
                f"{brief(text)} cannot be written ({e.strerror or type(e).__name__})"
            ) from None
    return p


def output_dir(text: str) -> Path:
    """A folder the run will write into: created here, and writable."""
    if not text or "\x00" in text:
        raise argparse.ArgumentTypeError(f"not a folder path: {brief(text)}")
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{brief(text)} is a file, not a folder")
    _writable_dir(p, "output folder")
    return p


#: the most ``--set`` overrides one command line takes, and the longest key path
MAX_OVERRIDES = 64
_MAX_KEY_CHARS = 200


def override(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` of ``--set``: a dotted key path (``grasp.cf_target``, ``steps.2.duration_s``) and a
    value read as one YAML scalar or flow collection (``0.3``, ``true``, ``[0.2, 0.5]``) by the bounded
    YAML reader."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key or len(key) > _MAX_KEY_CHARS or not all(p for p in key.split(".")):
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE with a dotted key path, got {brief(text)}")
    try:
        return key, parse_yaml(value, f"--set {brief(key, quote=False)}", max_bytes=4096, max_depth=4)
    except TwinConfigError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
