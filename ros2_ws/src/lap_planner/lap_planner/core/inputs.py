"""Reading the files a user hands us: bounded in size, strict in encoding, one YAML reading.

Every file input (config, authored track, centreline CSV, metadata) goes through here, so that
a bad file is one clear error, never a hang, a MemoryError or a traceback:

- ``read_text``: at most ``limit`` bytes (``/dev/zero`` or a huge file is refused after reading
  ``limit + 1`` bytes, not loaded whole), UTF-8 only (a latin-1 byte or UTF-16 is named with its
  byte offset), no NUL characters;
- ``load_yaml``: the YAML reading the ROS 2 parameter parser (rcl) uses for numbers, so the CLI
  and the nodes agree on a value (YAML 1.2 numbers: ``1e-8`` is a float, ``22:22`` a string, not
  the YAML 1.1 sexagesimal 1342); a duplicate key is an error (YAML says keys are unique; PyYAML
  would silently keep the last); aliases are limited (a "billion laughs" alias bomb expands
  exponentially), and so are nesting depth and the number of nodes;
- ``show``: a value as it goes into an error message, cut to a readable length.

Errors are raised as ``error_class(message)`` with the file named, so the caller picks
ConfigError or TrackError (both exit 2).
"""

from __future__ import annotations

import re
from pathlib import Path

import yaml

MAX_CONFIG_BYTES = 1 << 20          # 1 MiB: the default config is 8 kB
MAX_TRACK_BYTES = 16 << 20          # 16 MiB: a 100 km centreline at 1 m is about 5 MB
MAX_YAML_NODES = 100_000            # scalars, sequences and mappings after alias expansion
MAX_YAML_ALIASES = 100
MAX_YAML_DEPTH = 32
SHOW_CHARS = 60


def show(value, limit: int = SHOW_CHARS) -> str:
    """``repr(value)`` for an error message, at most ``limit`` characters."""
    text = repr(value)
    if len(text) > limit:
        text = f"{text[:limit - 20]}... ({len(text)} characters)"
    return text


def read_text(path: str | Path, limit: int, what: str, error_class) -> str:
    """The text of ``path`` (UTF-8, at most ``limit`` bytes)."""
    try:
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except OSError as exc:
        raise error_class(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    if len(data) > limit:
        raise error_class(f"{path}: {what} is larger than {limit // 1024} kB; allowed: a "
                          f"{what} of at most {limit // 1024} kB")
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise error_class(f"{path}: {what} is UTF-16; allowed: UTF-8 text")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error_class(f"{path}: {what} is not UTF-8 text (byte 0x{data[exc.start]:02x} at "
                          f"offset {exc.start}); allowed: UTF-8") from None
    if "\x00" in text:
        raise error_class(f"{path}: {what} contains a NUL character at offset "
                          f"{text.index(chr(0))}; allowed: text")
    return text.removeprefix("\ufeff")


# YAML 1.2 core-schema numbers (what rcl's parameter parser reads as int and double).
_INT = re.compile(r"^[-+]?[0-9]+$|^0x[0-9a-fA-F]+$|^0o[0-7]+$")
_FLOAT = re.compile(r"^[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?$"
                    r"|^[-+]?\.(inf|Inf|INF)$|^\.(nan|NaN|NAN)$")


class _Loader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 numbers, unique keys and bounded aliases, depth and size."""

    def __init__(self, stream):
        super().__init__(stream)
        self._aliases = 0
        self._depth = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_YAML_ALIASES:
                raise yaml.YAMLError(f"more than {MAX_YAML_ALIASES} aliases")
        self._depth += 1
        if self._depth > MAX_YAML_DEPTH:
            raise yaml.YAMLError(f"nested deeper than {MAX_YAML_DEPTH} levels")
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def compose_document(self):
        node = super().compose_document()
        sizes: dict[int, int | None] = {}

        def expanded(n) -> int:           # values counted once per reference, memoised
            if id(n) in sizes and sizes[id(n)] is None:
                raise yaml.YAMLError("a recursive alias (a value that contains itself)")
            if id(n) not in sizes:
                sizes[id(n)] = None
                children = (n.value if isinstance(n, yaml.SequenceNode) else
                            [x for kv in n.value for x in kv]
                            if isinstance(n, yaml.MappingNode) else [])
                sizes[id(n)] = 1 + sum(expanded(c) for c in children)
            return sizes[id(n)]

        if expanded(node) > MAX_YAML_NODES:
            raise yaml.YAMLError(f"more than {MAX_YAML_NODES} values after expanding aliases")
        return node

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
            except TypeError:
                raise yaml.constructor.ConstructorError(
                    None, None, "a mapping key must be a plain value",
                    key_node.start_mark) from None
            if duplicate:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {show(key)}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


# Replace the YAML 1.1 implicit resolvers of int and float (sexagesimal, '1_000', '1e-8' as a
# string) by the YAML 1.2 core schema's; booleans, null and strings stay as they are.
_Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers
            if tag not in ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float")]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver("tag:yaml.org,2002:int", _INT, list("-+0123456789"))
_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT, list("-+0123456789."))


def _construct_int(loader, node):
    text = loader.construct_scalar(node)
    if text.startswith("0o"):
        return int(text[2:], 8)
    return int(text, 0) if text.startswith("0x") else int(text, 10)


def _construct_float(loader, node):
    text = loader.construct_scalar(node).lower()
    if text.lstrip("+-") == ".inf":
        return float("-inf") if text.startswith("-") else float("inf")
    if text == ".nan":
        return float("nan")
    return float(text)


_Loader.add_constructor("tag:yaml.org,2002:int", _construct_int)
_Loader.add_constructor("tag:yaml.org,2002:float", _construct_float)


def load_yaml(text: str, source: str, error_class):
    """The YAML document in ``text`` (see the module docstring for the reading)."""
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise error_class(f"{source}:{line} is not valid YAML ({problem})"
                          .replace("\n", " ")) from None
    except RecursionError:
        raise error_class(f"{source}: YAML nested too deeply; allowed: at most "
                          f"{MAX_YAML_DEPTH} levels") from None


def load_yaml_file(path: str | Path, limit: int, what: str, error_class):
    return load_yaml(read_text(path, limit, what, error_class), str(path), error_class)
