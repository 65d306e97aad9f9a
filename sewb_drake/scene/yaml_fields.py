"""Which field of a YAML document does not fit its dataclass schema, and why.

pydrake's ``yaml_load_typed`` reports some mistakes without the field's name ("could not
convert string to float: 'abc'") or without its path ("The fields ['nope'] were unknown
to the schema"). When it refuses a document, :func:`misfit` walks the same document
against the schema and names the first field that does not fit, with its path, its value
and what was expected: ``controller.zeta = 'abc': expected a number``.

It reads the document with PyYAML (any ``!Tag`` taken as the name of a dataclass in a
Union, as ``yaml_load_typed`` does) and knows the field types the scenarios use:
dataclasses, Unions of dataclasses (by tag; untagged: the first) or with None, lists,
float, int, bool and str. Anything else it leaves alone.
"""

from __future__ import annotations

import dataclasses as dc
import difflib
import types
import typing

import yaml


class _Tagged(typing.NamedTuple):
    tag: str  # without the "!"
    value: typing.Any


class _Loader(yaml.SafeLoader):
    pass


def _tagged(loader: _Loader, suffix: str, node: yaml.Node) -> _Tagged:
    if isinstance(node, yaml.MappingNode):
        value = loader.construct_mapping(node, deep=True)
    elif isinstance(node, yaml.SequenceNode):
        value = loader.construct_sequence(node, deep=True)
    else:
        value = loader.construct_scalar(node)
    return _Tagged(suffix, value)


_Loader.add_multi_constructor("!", _tagged)


def not_a_document(text: str, source: str) -> str | None:
    """One line, ``WHERE: WHAT, expected ...``, when ``text`` is no YAML mapping: not YAML
    (WHERE = ``source:line:column`` of the parser's mark), empty, or another kind of
    value; None when it is a mapping (its fields are the schema's to judge)."""
    try:
        document = yaml.load(text, Loader=_Loader)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark else source
        what = " ".join(str(e.problem or e.context or "").split())
        return f"{where}: not valid YAML ({what}), expected a YAML mapping of scenario fields"
    except yaml.YAMLError as e:  # no mark: a reader's error (a control character, say)
        what = " ".join(str(e).split())
        return f"{source}: not valid YAML ({what}), expected a YAML mapping of scenario fields"
    except RecursionError:
        return f"{source}: nested too deeply to read, expected a YAML mapping of scenario fields"
    if document is None:
        return f"{source}: empty, expected a YAML mapping of scenario fields (name, task, ...)"
    if not isinstance(document, dict):
        kind = type(document.value if isinstance(document, _Tagged) else document).__name__
        return f"{source}: a {kind} {_short(document)}, expected a YAML mapping of scenario fields"
    return None


def _short(value: typing.Any, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def misfit(schema: type, text: str) -> str | None:
    """``"path = value: expected ..."`` for the first field of the YAML ``text`` that does
    not fit ``schema`` (a dataclass); None when none is found (or the text is not YAML)."""
    try:
        document = yaml.load(text, Loader=_Loader)
    except yaml.YAMLError:
        return None
    if document is None:
        return None
    found = _walk(schema, document, "")
    if found is None:
        return None
    path, value, expected = found
    return f"{path or '(the document)'} = {value!r}: expected {expected}"


def _join(path: str, key: typing.Any) -> str:
    return f"{path}.{key}" if path else str(key)


def _walk(t: typing.Any, node: typing.Any, path: str) -> tuple[str, typing.Any, str] | None:
    origin, args = typing.get_origin(t), typing.get_args(t)
    if origin in (typing.Union, types.UnionType):
        return _walk_union(args, node, path)
    if isinstance(node, _Tagged):
        if dc.is_dataclass(t) and node.tag == t.__name__:
            return _walk_fields(t, node.value, path)
        return path, f"!{node.tag}", (f"!{t.__name__} or no tag" if dc.is_dataclass(t)
                                      else "a value without a tag")
    if dc.is_dataclass(t):
        return _walk_fields(t, node, path)
    if origin is list:
        if not isinstance(node, list):
            return path, node, "a list"
        for i, item in enumerate(node):
            found = _walk(args[0] if args else typing.Any, item, f"{path}[{i}]")
            if found is not None:
                return found
        return None
    if t is float:
        return None if _is_number(node) else (path, node, "a number")
    if t is int:
        return None if _is_integer(node) else (path, node, "an integer")
    if t is bool:
        return None if isinstance(node, bool) else (path, node, "true or false")
    if t is str:
        return None if isinstance(node, str) else (path, node, "a string")
    return None


def _walk_fields(t: type, node: typing.Any, path: str) -> tuple[str, typing.Any, str] | None:
    if not isinstance(node, dict):
        return path, node, f"a mapping of {t.__name__}'s fields"
    hints = typing.get_type_hints(t)
    names = [f.name for f in dc.fields(t)]
    for key, value in node.items():
        if key not in names:
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            return _join(path, key), value, f"a field of {t.__name__}{hint}"
        found = _walk(hints[key], value, _join(path, key))
        if found is not None:
            return found
    return None


def _walk_union(args: tuple, node: typing.Any, path: str) -> tuple[str, typing.Any, str] | None:
    members = [a for a in args if a is not type(None)]
    if node is None:
        return None if len(members) < len(args) else (path, node, "a value")
    classes = [a for a in members if dc.is_dataclass(a)]
    if classes and len(classes) == len(members):
        if isinstance(node, _Tagged):
            named = [c for c in classes if c.__name__ == node.tag]
            if not named:
                return path, f"!{node.tag}", "one of " + ", ".join(f"!{c.__name__}"
                                                                  for c in classes)
            return _walk_fields(named[0], node.value, path)
        return _walk_fields(classes[0], node, path)
    if len(members) == 1:
        return _walk(members[0], node, path)
    return None


def _is_number(node: typing.Any) -> bool:
    if isinstance(node, bool):
        return False
    if isinstance(node, (int, float)):
        return True
    if isinstance(node, str):  # PyYAML reads 1e-3 as a string; yaml_load_typed a number
        try:
            float(node)
        except ValueError:
            return False
        return True
    return False


def _is_integer(node: typing.Any) -> bool:
    if isinstance(node, bool):
        return False
    if isinstance(node, int):
        return True
    return isinstance(node, str) and node.strip().lstrip("+-").isdigit()
