"""Typed, documented config sections.

Every section is a frozen dataclass whose fields are made with :func:`opt`,
which carries a one-line doc string. :func:`from_dict` builds a section from
a mapping and rejects unknown keys and wrong types at every level, naming the
offending key path.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import MISSING, field, fields, is_dataclass

from .errors import ConfigError


def opt(default, doc: str):
    """A config field with a default and a one-line description."""
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: type(d)(d), metadata={"doc": doc})
    if is_dataclass(default):
        return field(default_factory=lambda d=default: dataclasses.replace(d), metadata={"doc": doc})
    return field(default=default, metadata={"doc": doc})


def _check(value, tp, where: str):
    origin = typing.get_origin(tp)
    if tp is typing.Any:
        return value
    if origin in (typing.Union, types.UnionType):
        errors = []
        for alt in typing.get_args(tp):
            try:
                return _check(value, alt, where)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(f"{where}: {short(value)} is none of {tp}")
    if origin is typing.Literal:
        if value not in typing.get_args(tp):
            raise ConfigError(f"{where}: {short(value)} is not one of {list(typing.get_args(tp))}")
        return value
    if tp is type(None):
        if value is not None:
            raise ConfigError(f"{where}: expected null, got {short(value)}")
        return None
    if is_dataclass(tp):
        return from_dict(tp, value, where)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {short(value)}")
        (item,) = typing.get_args(tp)[:1] or (typing.Any,)
        return [_check(v, item, f"{where}[{i}]") for i, v in enumerate(value)]
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {short(value)}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {short(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {short(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {short(value)}")
        return value
    return value


def from_dict(cls, data, where: str = ""):
    """Build dataclass ``cls`` from ``data``; unknown keys and bad types raise ConfigError."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{where or cls.__name__}: expected a mapping, got {short(data)}")
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in fields(cls)}
    unknown = sorted((k for k in data if not isinstance(k, str) or k not in known), key=str)
    if unknown:
        prefix = f"{where}." if where else ""
        raise ConfigError(f"unknown config key {prefix}{short(unknown[0]).strip(chr(39))} "
                          f"(known: {', '.join(sorted(known))})")
    kwargs = {}
    for name, value in data.items():
        path = f"{where}.{name}" if where else name
        kwargs[name] = _check(value, hints[name], path)
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate()
    return obj


def to_dict(obj) -> dict:
    """A section as plain data (for writing the resolved config)."""
    out = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        out[f.name] = to_dict(v) if is_dataclass(v) else (list(v) if isinstance(v, tuple) else v)
    return out


def describe(cls, prefix: str = "") -> list[tuple[str, object, str]]:
    """``(key path, default, doc)`` for every field, for documentation and tests."""
    rows = []
    for f in fields(cls):
        path = f"{prefix}{f.name}"
        default = f.default if f.default is not MISSING else f.default_factory()  # type: ignore[misc]
        if is_dataclass(default):
            rows.extend(describe(type(default), path + "."))
        else:
            rows.append((path, default, f.metadata.get("doc", "")))
    return rows


# Bounds of a YAML document hslam reads: an alias expands to a copy of its anchor's
# node, so a few hundred bytes of nested aliases can stand for billions of nodes.
MAX_YAML_NODES = 100_000
SHORT_VALUE = 80  # characters of a value quoted in an error message


def short(value, limit: int = SHORT_VALUE) -> str:
    """``repr(value)`` cut to ``limit`` characters, without expanding a huge or deep value first."""
    import reprlib

    r = reprlib.Repr()
    r.maxlevel, r.maxlist, r.maxtuple, r.maxdict, r.maxset = 3, 6, 6, 6, 6
    r.maxstring = r.maxother = r.maxlong = limit
    text = r.repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _loader_class():
    """A ``yaml.SafeLoader`` that counts the nodes every alias stands for (``MAX_YAML_NODES``)
    and refuses recursive aliases, as a ``ConfigError``."""
    import yaml
    from yaml.events import AliasEvent

    class BoundedLoader(yaml.SafeLoader):
        def __init__(self, stream, path):
            super().__init__(stream)
            self.hslam_path = path
            self.hslam_sizes = {}  # id(node) -> nodes it expands to, set once the node is composed

        def hslam_fail(self, mark, what: str):
            line = f":{mark.line + 1}" if mark is not None else ""
            raise ConfigError(f"{self.hslam_path}{line}: {what}")

        def compose_node(self, parent, index):
            if self.check_event(AliasEvent):
                event = self.peek_event()
                node = super().compose_node(parent, index)
                if id(node) not in self.hslam_sizes:
                    self.hslam_fail(event.start_mark, f"alias *{event.anchor[:40]} refers to the node it is in "
                                                      "(a recursive alias)")
                return node
            node = super().compose_node(parent, index)
            if isinstance(node.value, list):
                kids = [n for item in node.value for n in (item if isinstance(item, tuple) else (item,))]
                size = 1 + sum(self.hslam_sizes[id(k)] for k in kids)
            else:
                size = 1
            if size > MAX_YAML_NODES:
                self.hslam_fail(node.start_mark, f"the document expands to more than {MAX_YAML_NODES} values "
                                                 "(aliases of aliases?); refused")
            self.hslam_sizes[id(node)] = size
            return node

    return BoundedLoader


def read_yaml(path, what: str = "config file"):
    """The YAML document in ``path``; ConfigError naming the file when it is missing, not YAML,
    or expands (through aliases) beyond ``MAX_YAML_NODES`` values."""
    from pathlib import Path

    import yaml

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not a text file (byte {e.start} is not UTF-8)") from None
    loader = _loader_class()(text, path)
    try:
        return loader.get_single_data()
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    finally:
        loader.dispose()
