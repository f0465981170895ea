"""Typed, documented config sections.

Every section is a frozen dataclass whose fields are made with :func:`opt`,
which carries a one-line doc string. :func:`from_dict` builds a section from
a mapping and rejects unknown keys and wrong types at every level, naming the
offending key path (a key of an earlier version, listed in the section's
``RENAMED`` table, is named with its replacement); NaN never passes for a number, nor does an infinity unless
the option accepts one (:func:`accepts_inf`). :func:`read_yaml` refuses
duplicate keys, nesting deeper than ``MAX_YAML_DEPTH`` and aliases expanding to
more than ``MAX_YAML_NODES`` values.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from dataclasses import MISSING, field, fields, is_dataclass

from .errors import ConfigError


def opt(default, doc: str, *, allow_inf: bool = False):
    """A config field with a default and a one-line description.

    Float values must be finite unless ``allow_inf`` (or the doc names ``inf``,
    e.g. "inf = no limit"); NaN is never accepted.
    """
    meta = {"doc": doc, "allow_inf": allow_inf}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    if is_dataclass(default):
        return field(default_factory=lambda d=default: dataclasses.replace(d), metadata=meta)
    return field(default=default, metadata=meta)


_INF_DOC = re.compile(r"(?<![A-Za-z])[+-]?\.?inf(inity)?(?![A-Za-z])", re.IGNORECASE)


def accepts_inf(f) -> bool:
    """Whether field ``f`` takes an infinite float: ``opt(..., allow_inf=True)`` or a doc naming inf."""
    return bool(f.metadata.get("allow_inf")) or bool(_INF_DOC.search(f.metadata.get("doc", "")))


def _check(value, tp, where: str, allow_inf: bool = False):
    origin = typing.get_origin(tp)
    if tp is typing.Any:
        return value
    if origin in (typing.Union, types.UnionType):
        errors = []
        alts = typing.get_args(tp)
        for alt in alts:
            try:
                return _check(value, alt, where, allow_inf)
            except ConfigError as e:
                errors.append((alt, e))
        real = [(alt, e) for alt, e in errors if alt is not type(None)]
        if value is not None and len(real) == 1:  # "X or null": the X error says more
            raise real[0][1]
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
        return [_check(v, item, f"{where}[{i}]", allow_inf) for i, v in enumerate(value)]
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {short(value)}")
        try:
            number = float(value)
        except OverflowError:  # an integer beyond any float
            raise ConfigError(f"{where}: {short(value)} is too large for a number") from None
        if math.isnan(number):
            raise ConfigError(f"{where}: NaN is not accepted (give a finite number)")
        if math.isinf(number) and not allow_inf:
            raise ConfigError(f"{where}: {number} is not accepted (give a finite number)")
        return number
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {short(value)}")
        if not -2**63 <= value < 2**63:  # beyond int64: no count or index is that large (and later messages stay short)
            raise ConfigError(f"{where}: {short(value)} is too large for an integer")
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
        renamed = getattr(cls, "RENAMED", {})
        old = next((k for k in unknown if k in renamed), None)
        if old is not None:
            raise ConfigError(f"config key {prefix}{old} was {renamed[old]}")
        raise ConfigError(f"unknown config key {prefix}{short(unknown[0]).strip(chr(39))} "
                          f"(known: {', '.join(sorted(known))})")
    kwargs = {}
    for name, value in data.items():
        path = f"{where}.{name}" if where else name
        try:
            kwargs[name] = _check(value, hints[name], path, accepts_inf(known[name]))
        except RecursionError:
            raise ConfigError(f"{path}: nested too deeply") from None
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
MAX_YAML_BYTES = 16 << 20  # characters read from a YAML file
MAX_YAML_DEPTH = 64  # nested mappings/lists (configs need a handful; PyYAML itself recurses)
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
    """A ``yaml.SafeLoader`` that counts the nodes every alias stands for (``MAX_YAML_NODES``),
    bounds nesting (``MAX_YAML_DEPTH``) and refuses recursive aliases and duplicate keys
    (naming the key path), each as a ``ConfigError``."""
    import yaml
    from yaml.events import AliasEvent
    from yaml.nodes import ScalarNode

    class BoundedLoader(yaml.SafeLoader):
        def __init__(self, stream, path):
            super().__init__(stream)
            self.hslam_path = path
            self.hslam_keys = []   # key path of the node being composed
            self.hslam_sizes = {}  # id(node) -> (values it expands to, depth), once the node is composed

        def hslam_fail(self, mark, what: str):
            line = f":{mark.line + 1}" if mark is not None else ""
            raise ConfigError(f"{self.hslam_path}{line}: {what}")

        def hslam_where(self) -> str:
            text = "".join(k if k.startswith("[") else f".{k}" for k in self.hslam_keys if k).lstrip(".")
            return f" at {text[:60]}..." if len(text) > 60 else (f" at {text}" if text else "")

        def compose_node(self, parent, index):
            if self.check_event(AliasEvent):
                event = self.peek_event()
                node = super().compose_node(parent, index)
                if id(node) not in self.hslam_sizes:
                    self.hslam_fail(event.start_mark, f"alias *{event.anchor[:40]} refers to the node it is in "
                                                      "(a recursive alias)")
                return node
            if isinstance(index, ScalarNode):
                label = str(index.value)[:40]
            else:  # a list item, or a mapping's key / the document (no path of their own)
                label = f"[{index}]" if isinstance(index, int) else ""
            self.hslam_keys.append(label)
            if len(self.hslam_keys) > MAX_YAML_DEPTH:
                self.hslam_fail(self.peek_event().start_mark,
                                f"nested deeper than {MAX_YAML_DEPTH} levels{self.hslam_where()}")
            try:
                node = super().compose_node(parent, index)
            finally:
                self.hslam_keys.pop()
            size, depth = 1, 1
            if isinstance(node.value, list):
                kids = [n for item in node.value for n in (item if isinstance(item, tuple) else (item,))]
                for k in kids:
                    size += self.hslam_sizes[id(k)][0]
                    depth = max(depth, self.hslam_sizes[id(k)][1] + 1)
            if size > MAX_YAML_NODES:
                self.hslam_fail(node.start_mark, f"the document expands to more than {MAX_YAML_NODES} values "
                                                 "(aliases of aliases?); refused")
            if depth > MAX_YAML_DEPTH:
                self.hslam_fail(node.start_mark, f"nested deeper than {MAX_YAML_DEPTH} levels (through aliases)")
            self.hslam_sizes[id(node)] = (size, depth)
            return node

        def compose_mapping_node(self, anchor):
            node = super().compose_mapping_node(anchor)
            seen = {}
            for key, _ in node.value:
                if not isinstance(key, ScalarNode) or key.tag == "tag:yaml.org,2002:merge":
                    continue
                ident = (key.tag, key.value)
                if ident in seen:
                    path = ".".join([*(k for k in self.hslam_keys if k), str(key.value)[:40]])
                    path = path.replace(".[", "[").lstrip(".")
                    self.hslam_fail(key.start_mark, f"duplicate key {path} (first on line {seen[ident] + 1}); "
                                                    "give each key once")
                seen[ident] = key.start_mark.line
            return node

    return BoundedLoader


def read_yaml(path, what: str = "config file"):
    """The YAML document in ``path``; ConfigError naming the file when it is missing, not YAML,
    holds a duplicate key, nests deeper than ``MAX_YAML_DEPTH`` or expands (through aliases)
    beyond ``MAX_YAML_NODES`` values."""
    from pathlib import Path

    import yaml

    import os
    import stat

    path = Path(path)
    try:
        mode = os.stat(path).st_mode
        if stat.S_ISDIR(mode):
            raise ConfigError(f"{path}: a folder, not a {what}")
        if not stat.S_ISREG(mode):  # a FIFO would block the read, /dev/zero never end
            raise ConfigError(f"{path}: not a regular file (a FIFO or device?); give a YAML {what}")
        with open(path, encoding="utf-8") as f:
            text = f.read(MAX_YAML_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not a text file (byte {e.start} is not UTF-8)") from None
    if len(text) > MAX_YAML_BYTES:
        raise ConfigError(f"{path}: larger than {MAX_YAML_BYTES >> 20} MiB; not a {what}")
    loader = _loader_class()(text, path)
    try:
        return loader.get_single_data()
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}:{yaml_error(e)}") from None
    finally:
        loader.dispose()


def yaml_error(e) -> str:
    """A YAML parse error as ``LINE:COLUMN: not valid YAML: problem (context)`` (one line; PyYAML's own text
    spans several and names ``"<unicode string>"`` instead of the file), or ``" not valid YAML: ..."``
    where it has no position."""
    mark = getattr(e, "problem_mark", None)
    what = " ".join(p for p in (getattr(e, "problem", None), getattr(e, "context", None) and f"({e.context})") if p)
    if mark is None:
        return f" not valid YAML: {what or e}".replace("\n", " ")
    return f"{mark.line + 1}:{mark.column + 1}: not valid YAML: {what or 'parse error'}"
