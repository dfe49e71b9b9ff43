"""What Foxglove's JSON-schema parser accepts, as a checker for our channels.

Foxglove (the app and the open-source Studio) turns a ``jsonschema`` channel's
schema into message definitions for its panels, and drops the topic when the
schema has a shape it does not handle. The rules below restate that parser's
behaviour (``parseJsonSchema`` in Foxglove Studio's ``mcap-support``
package); :func:`schema_problems` lists every place a schema breaks them, so
the tests can hold the run log's schemas to them.

- Every object, the root included, has ``"type": "object"`` and a
  ``properties`` mapping (possibly empty).
- A property has exactly one ``type`` (a string, never a list such as
  ``["object", "null"]``): ``boolean``, ``string``, ``number``, ``integer``,
  ``object`` or ``array``; ``null`` is not a field type.
- A string may carry ``contentEncoding`` only as ``base64``.
- An array's ``items`` is one schema of type ``boolean``, ``string`` (without
  ``contentEncoding``), ``number``, ``integer`` or ``object``: no arrays of
  arrays.
- ``oneOf`` is accepted only as an enumeration whose alternatives all have a
  numeric ``const``.

Beyond the parser, integers in messages must stay below 2^53 to survive a
JavaScript reader: :func:`unsafe_integers` finds those that do not.
"""

from __future__ import annotations

from typing import Any

SCALARS = ("boolean", "string", "number", "integer")
JS_SAFE_INTEGER = 2**53 - 1


def _object_problems(schema: Any, path: str) -> list[str]:
    if not isinstance(schema, dict) or schema.get("type") != "object":
        got = schema.get("type") if isinstance(schema, dict) else schema
        return [f"{path}: expected \"type\": \"object\", got {got!r}"]
    props = schema.get("properties")
    if not isinstance(props, dict):
        return [f"{path}: an object needs a \"properties\" mapping"]
    problems: list[str] = []
    for name, field in props.items():
        problems += _field_problems(field, f"{path}.{name}")
    return problems


def _field_problems(field: Any, path: str) -> list[str]:
    if not isinstance(field, dict):
        return [f"{path}: a property's schema must be an object"]
    if "oneOf" in field:
        alts = field["oneOf"]
        if isinstance(alts, list) and all(
            isinstance(a, dict) and isinstance(a.get("const"), int | float) for a in alts
        ):
            return []
        return [f"{path}: oneOf alternatives must all have numeric const values"]
    kind = field.get("type")
    if isinstance(kind, list):
        return [f"{path}: type unions such as {kind} are not supported (omit absent values)"]
    if kind == "string":
        enc = field.get("contentEncoding")
        return [] if enc in (None, "base64") else [f"{path}: contentEncoding {enc!r}"]
    if kind in SCALARS:
        return []
    if kind == "object":
        return _object_problems(field, path)
    if kind == "array":
        items = field.get("items")
        if not isinstance(items, dict):
            return [f"{path}: an array needs one \"items\" schema"]
        item_kind = items.get("type")
        if item_kind == "object":
            return _object_problems(items, f"{path}[]")
        if item_kind == "string" and items.get("contentEncoding") is not None:
            return [f"{path}[]: contentEncoding is not supported on array items"]
        if item_kind in SCALARS:
            return []
        return [f"{path}[]: array items of type {item_kind!r} are not supported"]
    return [f"{path}: unsupported type {kind!r}"]


def schema_problems(schema: dict[str, Any], name: str = "schema") -> list[str]:
    """Every place ``schema`` breaks Foxglove's JSON-schema parser (empty when none)."""
    return _object_problems(schema, name)


def unsafe_integers(value: Any, path: str = "$") -> list[str]:
    """Paths of integers in a JSON value beyond JavaScript's exact range (±2^53 − 1)."""
    if isinstance(value, bool):
        return []
    if isinstance(value, int):
        return [path] if abs(value) > JS_SAFE_INTEGER else []
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in unsafe_integers(v, f"{path}.{k}")]
    if isinstance(value, list):
        return [p for i, v in enumerate(value) for p in unsafe_integers(v, f"{path}[{i}]")]
    return []
