"""Read a spec file as YAML, strictly: one-line errors for every way a file can be wrong.

Two departures from PyYAML's safe loader, both for what users write:
- numbers in exponent notation without a dot (`1e-3`, `1e3`, `2E+4`) are floats (YAML 1.1
  requires a dot, so PyYAML reads them as strings; YAML 1.2 and JSON read them as numbers);
- a key repeated in one mapping is an error naming both lines (PyYAML keeps the last one
  silently, so a repeated `method:` would change the law without a word).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from ..errors import TankctlError

# YAML 1.2 core-schema floats that YAML 1.1 misses: an exponent without a dot.
_EXP_FLOAT = re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$")


class StrictLoader(yaml.SafeLoader):
    """SafeLoader + exponent floats + duplicate-key errors."""


StrictLoader.add_implicit_resolver("tag:yaml.org,2002:float", _EXP_FLOAT, list("-+0123456789"))


def _mapping(loader: StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    # Only the keys written in this mapping count: one merged in by `<<` may be overridden.
    own = [key for key, _ in node.value if key.tag != "tag:yaml.org,2002:merge"]
    seen: dict[Any, int] = {}
    for key_node in own:
        key = loader.construct_object(key_node, deep=True)
        try:
            hash(key)
        except TypeError:
            raise yaml.constructor.ConstructorError(
                "while reading a mapping", node.start_mark, f"unhashable key {key!r}", key_node.start_mark) from None
        line = key_node.start_mark.line + 1
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r} (first at line {seen[key]}); each key may appear once",
                key_node.start_mark)
        seen[key] = line
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)


def parse_yaml(text: str, source: str) -> Any:
    """The YAML document in text; TankctlError with the line and column if it is malformed."""
    try:
        return yaml.load(text, Loader=StrictLoader)  # noqa: S506 - StrictLoader is a SafeLoader
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = " ".join(str(exc.problem or exc).split())
        raise TankctlError(f"{source}: malformed YAML{where}: {problem}") from None
    except yaml.YAMLError as exc:
        raise TankctlError(f"{source}: malformed YAML: {' '.join(str(exc).split())}") from None
    except RecursionError:
        raise TankctlError(f"{source}: YAML nested too deeply") from None


def read_yaml_file(path: Path) -> Any:
    """The YAML document in the file at path: it must be a readable, non-empty UTF-8 text file."""
    try:
        data = path.read_bytes()
    except IsADirectoryError:
        raise TankctlError(f"spec {str(path)!r} is a folder; expected a YAML file") from None
    except OSError as exc:
        raise TankctlError(f"spec {str(path)!r} cannot be read: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TankctlError(f"spec {str(path)!r} is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                           f"{exc.start}); expected a YAML file") from None
    raw = parse_yaml(text, str(path))
    if raw is None:  # no content, or comments only (also /dev/null)
        raise TankctlError(f"spec {str(path)!r} is empty; expected a YAML mapping (start from `tankctl example-spec`)")
    return raw
