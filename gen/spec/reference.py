"""Render the spec reference (markdown) from the JSON Schema, so the docs cannot drift."""

from __future__ import annotations

from ..paper import CITATION
from .load import DEFAULT_SINGULAR_THRESHOLD
from .schema import SCHEMA

HEADER = """# Task spec reference

GENERATED from `gen/spec/schema.py` by `tankctl spec-reference` -- do not edit; a test
checks that this file matches the schema. `tankctl example-spec` prints a commented spec.

A spec is a YAML mapping. Units: SI (m, rad, s, N, Nm, J). Required keys are marked
**required**. Defaults: `robot.lock` none, `robot.frames` none, `tasks[].beta` 0,
`tasks[].saturation` none (unsaturated), `scenario.dq0` zeros, `scenario.duration` 5 s,
`scenario.initial` the task values at q0, `singular_threshold` {eps}. Every number must be
finite (exponent forms such as `1e-3` are numbers); a key may appear only once per mapping.
Names: the controller `name` becomes the C prefix and part of file names, task names become
C macros (compared ignoring case: `x1` and `X1` collide). Equation numbers (n) refer to
{citation}.

| key | type | description |
|---|---|---|
"""


def _type(node: dict) -> str:
    if "enum" in node:
        return " \\| ".join(f"`{v}`" for v in node["enum"])
    if "const" in node:
        return f"`{node['const']}`"
    if "anyOf" in node:
        return " or ".join(_type(n) for n in node["anyOf"])
    t = node.get("type", "")
    if t == "string" and "pattern" in node:
        limit = f", at most {node['maxLength']} characters" if "maxLength" in node else ""
        return f"string matching `{node['pattern']}`{limit}"
    if t == "array":
        items = node.get("items", {})
        size = ""
        if node.get("minItems") and node.get("minItems") == node.get("maxItems"):
            size = f"[{node['minItems']}]"
        return f"list{size} of {_type(items) if isinstance(items, dict) else 'values'}"
    return t or "value"


def _rows(node: dict, path: str, required: bool) -> list[str]:
    req = " **required**" if required else ""
    rows = [f"| `{path}` | {_type(node)} | {node.get('description', '')}{req} |"] if path else []
    items = node.get("items")
    if node.get("type") == "array" and isinstance(items, dict) and "properties" in items:
        node, path = items, f"{path}[]"
    needed = set(node.get("required", []))
    for key, child in node.get("properties", {}).items():
        rows += _rows(child, f"{path}.{key}" if path else key, key in needed)
    return rows


def render_markdown() -> str:
    return HEADER.format(eps=DEFAULT_SINGULAR_THRESHOLD, citation=CITATION) + "\n".join(_rows(SCHEMA, "", True)) + "\n"
