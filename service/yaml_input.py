"""Reading user-written YAML strictly: UTF-8 only, no duplicate keys, one-line errors.

PyYAML's ``safe_load`` silently keeps the last of two equal keys and raises
multi-line errors (or ``UnicodeDecodeError`` for a file that is not UTF-8).
:func:`read_yaml_file` gives every one of these as a :class:`YamlInputError`
whose message is one line: ``FILE: KEY: what`` for a duplicate key, ``FILE:
not valid YAML at line L, column C: what`` or ``FILE: not UTF-8 text ...``.
"""

from __future__ import annotations

from pathlib import Path

import yaml
from yaml.constructor import ConstructorError
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode


class YamlInputError(ValueError):
    """A YAML file that cannot be read; the message is one line naming the file."""


class DuplicateKeyError(ConstructorError):
    """Two equal keys in one mapping: ``path`` (dotted) and both lines (1-based)."""

    def __init__(self, path: str, line: int, first_line: int) -> None:
        super().__init__(None, None, f"duplicate key {path} at line {line} "
                                     f"(first given at line {first_line})")
        self.path, self.line, self.first_line = path, line, first_line


def _join(path: str, key: object) -> str:
    if isinstance(key, int) and not isinstance(key, bool):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else str(key)


class UniqueKeySafeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a mapping with two equal keys.

    The whole document is checked before it is constructed, so the error
    gives the dotted path of the repeated key and the lines of both.
    Merge keys (``<<``) follow YAML's rules and are not duplicates.
    """

    def construct_document(self, node: Node):
        self._check_duplicates(node, "", set())
        return super().construct_document(node)

    def _check_duplicates(self, node: Node, path: str, seen_nodes: set[int]) -> None:
        if id(node) in seen_nodes:  # aliases: each node once
            return
        seen_nodes.add(id(node))
        if isinstance(node, SequenceNode):
            for i, child in enumerate(node.value):
                self._check_duplicates(child, _join(path, i), seen_nodes)
        elif isinstance(node, MappingNode):
            first: dict = {}
            for key_node, value_node in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    self._check_duplicates(value_node, path, seen_nodes)
                    continue
                key = (self.construct_object(key_node) if isinstance(key_node, ScalarNode)
                       else None)
                line = key_node.start_mark.line + 1
                try:
                    if key in first:
                        raise DuplicateKeyError(_join(path, key), line, first[key])
                    first[key] = line
                except TypeError:  # an unhashable key; the constructor reports it
                    pass
                self._check_duplicates(value_node, _join(path, key), seen_nodes)


def _decode(raw: bytes, source: str) -> str:
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        column = e.start - (raw.rfind(b"\n", 0, e.start) + 1) + 1
        raise YamlInputError(
            f"{source}: not UTF-8 text (byte 0x{raw[e.start]:02x} at line {line}, column "
            f"{column}); save the file as UTF-8"
        ) from None


def _yaml_error(e: yaml.YAMLError, source: str) -> YamlInputError:
    if isinstance(e, DuplicateKeyError):
        return YamlInputError(f"{source}: {e.path}: duplicate key at line {e.line} "
                              f"(first given at line {e.first_line}); keep one")
    if isinstance(e, yaml.reader.ReaderError):
        return YamlInputError(f"{source}: not valid YAML: character #x{e.character:04x} at "
                              f"position {e.position} is not allowed in YAML text")
    mark = getattr(e, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
    problem = getattr(e, "problem", None)
    return YamlInputError(f"{source}: not valid YAML{where}" + (f": {problem}" if problem else ""))


def parse_yaml_text(text: str, source: str) -> object:
    """The YAML document of ``text``; YamlInputError (one line, names ``source``)."""
    try:
        return yaml.load(text, Loader=UniqueKeySafeLoader)  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as e:
        raise _yaml_error(e, source) from None
    except RecursionError:
        raise YamlInputError(f"{source}: not valid YAML: nested too deeply") from None


def read_yaml_file(path: str | Path, source: str | None = None) -> object:
    """Read a UTF-8 YAML file strictly (see the module docstring).

    ``source`` is the name errors give (default: the path). A missing or
    unreadable file is a :class:`YamlInputError` too.
    """
    path = Path(path)
    source = str(path) if source is None else source
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise YamlInputError(f"{source}: no such file") from None
    except IsADirectoryError:
        raise YamlInputError(f"{source}: is a folder, not a file") from None
    except OSError as e:
        raise YamlInputError(f"{source}: cannot read: {e.strerror}") from None
    return parse_yaml_text(_decode(raw, source), source)


def decode_yaml_bytes(raw: bytes, source: str) -> str:
    """``raw`` as text (UTF-8, an optional BOM dropped); YamlInputError otherwise."""
    return _decode(raw, source)
