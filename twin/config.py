"""One declarative config mechanism: a config file's kind is a tree of :class:`Section` structs.

Each field is declared once, as a type annotation with its bounds, unit and doc line
(``Annotated[float, Meta(gt=0, le=1.0, description="...", extra_json_schema={"unit": "m/s"})]``) and
its default. From that one declaration come the parsing (:func:`parse`: strict types, unknown keys
refused, bounds checked), the one-line error messages naming the key path, the docs table
(:func:`doc_table`) and the JSON Schema shipped for editors (:func:`json_schema`,
``twin/schemas/``). Checks across fields live in a section's ``__post_init__``.

The structs are msgspec's: it is already a dependency of the dashboard (viser), it converts a
parsed YAML mapping in about a microsecond, its errors name the path without rendering the value
(an untrusted file's value is never echoed at length), and it writes JSON Schema from the same
types. pydantic, the alternative measured, is a 10 MB extra dependency (here only through Ray),
twice as slow to import and to validate, and renders the offending value in its messages.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, TypeVar

import msgspec

from twin.errors import TwinConfigError, brief

__all__ = ["SCHEMA_DIR", "Section", "doc_table", "json_schema", "meta", "parse", "schema_path"]

#: the JSON Schemas shipped with the package (one per kind of YAML file)
SCHEMA_DIR = Path(__file__).with_name("schemas")

S = TypeVar("S", bound="Section")


class Section(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """A mapping of a config file: unknown keys are refused, every field is typed and bounded.
    Subclasses restate ``frozen=True`` (``class Limits(Section, frozen=True)``) for type checkers."""


def meta(description: str = "", unit: str | None = None, why: str | None = None, **bounds: Any) -> Any:
    """A field's doc line, unit, the reason for its bounds, and the bounds (``ge``, ``gt``, ``le``,
    ``lt``, ``min_length``, ...) as a msgspec ``Meta`` for ``Annotated[type, meta(...)]``."""
    extra = {k: v for k, v in (("unit", unit), ("why", why)) if v}
    return msgspec.Meta(description=description or None, extra_json_schema=extra or None, **bounds)


_AT = re.compile(r"^(?P<what>.*?)(?: - at (?P<key>`key` in )?`\$(?P<path>[^`]*)`)?$", re.S)
_BOUND = re.compile(r"^Expected `(?P<type>[^`]+)` (?P<op>[<>]=?) (?P<bound>\S+)$")
_FIELD = re.compile(r"^Object (?P<kind>contains unknown|missing required) field `(?P<name>[^`]*)`$")


def _unwrap(t: Any, extras: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
    """An inspected type without its ``Annotated`` metadata, and the JSON-schema extras
    (description, unit, why) gathered on the way (those given first win)."""
    out = dict(extras or {})
    while isinstance(t, msgspec.inspect.Metadata):
        out = {**(t.extra_json_schema or {}), **out}
        t = t.type
    return t, out


def _type_at(cls: type, path: str) -> tuple[Any, dict[str, Any]]:
    """The inspected type at a key path (``limits.workspace.z_m[1]``: fields and list or tuple
    indices) and the extras of the last field named on it and of its items; (None, {}) if none."""
    t, extras = _unwrap(msgspec.inspect.type_info(cls))
    for part in re.findall(r"[^.\[\]]+", path):
        if part.isdigit():
            if isinstance(t, msgspec.inspect.TupleType):
                t = t.item_types[int(part)]
            elif hasattr(t, "item_type"):  # a list or a tuple of any length
                t = t.item_type
            t, extras = _unwrap(t, extras)
            continue
        if not isinstance(t, msgspec.inspect.StructType):
            return None, {}
        t, extras = _unwrap(next((f.type for f in t.fields if f.encode_name == part), None))
    return t, extras


def _struct_at(cls: type, path: str) -> type | None:
    """The section class at a key path, if any."""
    t, _ = _type_at(cls, path)
    return t.cls if isinstance(t, msgspec.inspect.StructType) else None


def _literal_values(cls: type, path: str) -> list[str]:
    """The values a ``Literal`` field (or a union with one) at ``path`` allows."""
    t, _ = _type_at(cls, path)
    options = t.types if isinstance(t, msgspec.inspect.UnionType) else (t,)
    return [str(v) for o in options if isinstance(o, msgspec.inspect.LiteralType) for v in o.values]


def _message(cls: type, e: msgspec.ValidationError, where: str) -> str:
    m = _AT.match(str(e))
    what = m.group("what") if m else str(e)
    path = (m.group("path") or "").lstrip(".") if m else ""
    if m and m.group("key"):
        return f"{where} {path}: keys must be strings".replace(" :", ":")
    f = _FIELD.match(what)
    if f:
        section = _struct_at(cls, path)
        known = sorted(fld.encode_name for fld in msgspec.structs.fields(section)) if section else []
        key = f"{path}.{f.group('name')}" if path else f.group("name")
        if f.group("kind") == "contains unknown":
            text = f"{where} {brief(key, quote=False)}: unknown key; known: {', '.join(known)}"
        else:
            text = f"{where} {key}: required"
        return brief(" ".join(text.split()), quote=False, limit=400)
    field_name, sep, rest = what.partition(": ")
    if sep and re.fullmatch(r"\w+", field_name):  # a section's own check names its field
        path, what = f"{path}.{field_name}" if path else field_name, rest
    if what.startswith("Invalid enum value"):
        allowed = _literal_values(cls, path)
        got = what.removeprefix("Invalid enum value").strip()
        what = f"must be one of {', '.join(allowed)}; got {got}" if allowed else what
    what = re.sub(r"^Expected `array` of length >= 1$", "must be a non-empty list", what)
    what = re.sub(r"^Expected `array` of length ([<>]=) (\d+)$", r"must be a list of length \1 \2", what)
    b = _BOUND.match(what)
    if b:
        what = f"must be {b.group('op')} {b.group('bound')}"
        why = _type_at(cls, path)[1].get("why")
        if why:
            what += f" ({why})"
    else:
        what = re.sub(r"^Expected `([^`]+)`, got `([^`]+)`$", r"must be \1, got \2", what).replace("`", "")
    text = f"{where} {path}: {what}" if path else f"{where}: {what}"
    return brief(" ".join(text.split()), quote=False, limit=400)


def parse(cls: type[S], data: Any, where: str) -> S:
    """``data`` (a parsed YAML mapping) as ``cls``; a :class:`TwinConfigError` naming the key path."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise TwinConfigError(f"{where}: must be a mapping, got {type(data).__name__}")
    try:
        return msgspec.convert(data, cls, strict=True)
    except msgspec.ValidationError as e:
        raise TwinConfigError(_message(cls, e, where)) from None


def json_schema(cls: type) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a config kind."""
    body = msgspec.json.schema(cls)
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **body}


def schema_path(kind: str) -> Path:
    return SCHEMA_DIR / f"{kind}.schema.json"


def schema_text(cls: type) -> str:
    return json.dumps(json_schema(cls), indent=2, sort_keys=True) + "\n"


def _kind(t: Any) -> str:
    if isinstance(t, msgspec.inspect.Metadata):
        return _kind(t.type)
    if isinstance(t, msgspec.inspect.LiteralType):
        return " / ".join(map(str, t.values))
    if isinstance(t, msgspec.inspect.UnionType):
        return " or ".join(_kind(x) for x in t.types)
    if isinstance(t, msgspec.inspect.TupleType):
        return f"[{', '.join(_kind(x) for x in t.item_types)}]"
    if isinstance(t, msgspec.inspect.ListType | msgspec.inspect.VarTupleType):
        return f"list of {_kind(t.item_type)}"
    if isinstance(t, msgspec.inspect.StructType):
        return "{" + ", ".join(f.encode_name for f in t.fields) + "}"
    return type(t).__name__.removesuffix("Type").lower().replace("none", "null")


def _rows(cls: type, prefix: str) -> Iterator[tuple[str, str, str, str]]:
    info: Any = msgspec.inspect.type_info(cls)
    for f in info.fields:
        key = f"{prefix}{f.encode_name}"
        t, extras = _unwrap(f.type)
        if isinstance(t, msgspec.inspect.StructType):
            yield from _rows(t.cls, key + ".")
            continue
        if f.required:
            default = "required"
        elif f.default_factory is not msgspec.NODEFAULT:
            default = json.dumps(msgspec.to_builtins(f.default_factory()))
        else:
            default = json.dumps(msgspec.to_builtins(f.default))
        bounded = t
        if isinstance(t, msgspec.inspect.UnionType):  # an optional value: its doc and bounds are the value's
            for member in t.types:
                inner, more = _unwrap(member, extras)
                if not isinstance(inner, msgspec.inspect.NoneType):
                    bounded, extras = inner, more
        bounds = [
            f"{sym} {getattr(bounded, name)}"
            for name, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<"))
            if getattr(bounded, name, None) is not None
        ]
        unit = f" [{extras['unit']}]" if extras.get("unit") else ""
        desc = extras.get("description", "")
        if extras.get("why"):
            desc += f" (bounds: {extras['why']})"
        yield key, ", ".join([_kind(t), *bounds]) + unit, default, desc


def doc_table(cls: type) -> str:
    """A markdown table of every key of a config kind: key path, type and bounds, default, meaning."""
    lines = ["| key | type, bounds [unit] | default | meaning |", "| --- | --- | --- | --- |"]
    for key, spec, default, desc in _rows(cls, ""):
        lines.append(f"| `{key}` | {spec} | {default} | {desc} |")
    return "\n".join(lines) + "\n"
