"""Safe YAML loading into located nodes.

What railcert refuses, and why:

* Anything but plain data: no tags (``!!python/object``, custom ``!tags``), so
  loading a scenario can never run code.
* Duplicate keys: YAML parsers usually keep the last one silently, which makes
  a file mean something other than what its reader sees.
* Files over :data:`MAX_FILE_BYTES` and alias expansions over
  :data:`MAX_NODES` values (a "billion laughs" file).
* Mappings and lists nested deeper than :data:`MAX_DEPTH` levels, in the text
  or through aliases: every stage after parsing walks the tree recursively,
  and no scenario needs more than a dozen levels.
* Control characters (NUL, ESC, ...), reported at their line and column.
* Anything but a regular file: a directory, FIFO, device or socket is named as
  such (reading a FIFO or a device could block or never end).

Scalars resolve by the YAML 1.2 core schema, not PyYAML's YAML 1.1 defaults:
only ``true``/``false`` are booleans (``no``, ``off`` and ``n`` stay strings —
the "Norway problem"), ``1e3`` is a float, ``0o17`` and ``0x1F`` are ints,
``1_000`` and ``12:30`` are strings and dates are not converted.
"""

from __future__ import annotations

import math
import os
import re
import stat

import yaml

from railcert.harness.errors import IncludeError, Issue, Loc, ScenarioSyntaxError, raise_issues
from railcert.harness.scenario.nodes import MapNode, Node, ScalarNode, SeqNode

__all__ = ["MAX_DEPTH", "MAX_FILE_BYTES", "MAX_NODES", "file_kind", "load_yaml_file", "load_yaml_text",
           "read_source"]

#: Largest scenario file read (bytes).  Real campaigns are a few kilobytes.
MAX_FILE_BYTES = 1_000_000
#: Largest number of values after alias expansion.
MAX_NODES = 200_000
#: Deepest nesting of mappings and lists (the document's top-level mapping is level 1).
MAX_DEPTH = 64

_STR = "tag:yaml.org,2002:str"
_NULL = "tag:yaml.org,2002:null"
_BOOL = "tag:yaml.org,2002:bool"
_INT = "tag:yaml.org,2002:int"
_FLOAT = "tag:yaml.org,2002:float"
_MAP = "tag:yaml.org,2002:map"
_SEQ = "tag:yaml.org,2002:seq"
_MERGE = "tag:yaml.org,2002:merge"


class _CoreResolver(yaml.resolver.Resolver):
    """YAML 1.2 core schema implicit resolvers (https://yaml.org/spec/1.2.2/#1032-tag-resolution)."""


_CoreResolver.yaml_implicit_resolvers = {}
for _tag, _regexp, _first in (
    (_NULL, r"^(?:~|null|Null|NULL|)$", ["~", "n", "N", ""]),
    (_BOOL, r"^(?:true|True|TRUE|false|False|FALSE)$", list("tTfF")),
    (_INT, r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$", list("-+0123456789")),
    (_FLOAT, r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?"
             r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$", list("-+0123456789.")),
    (_MERGE, r"^(?:<<)$", ["<"]),
):
    _CoreResolver.add_implicit_resolver(_tag, re.compile(_regexp), _first)


class _TooDeep(Exception):
    def __init__(self, mark):
        super().__init__()
        self.mark = mark


def _depth_message() -> str:
    return (f"mappings and lists are nested more than {MAX_DEPTH} levels deep; scenario files are refused "
            "beyond that (flatten the structure or split it with include:)")


class _Loader(yaml.reader.Reader, yaml.scanner.Scanner, yaml.parser.Parser,
              yaml.composer.Composer, _CoreResolver):
    def __init__(self, stream):
        yaml.reader.Reader.__init__(self, stream)
        yaml.scanner.Scanner.__init__(self)
        yaml.parser.Parser.__init__(self)
        yaml.composer.Composer.__init__(self)
        _CoreResolver.__init__(self)
        self.depth = 0

    def compose_node(self, parent: yaml.Node | None, index: object) -> yaml.Node | None:
        # PyYAML composes recursively: stop at MAX_DEPTH, long before Python's recursion limit
        # (about 480 levels) would end the parse with a RecursionError and no location
        event = self.peek_event()
        nested = isinstance(event, (yaml.SequenceStartEvent, yaml.MappingStartEvent))
        if nested:
            self.depth += 1
            if self.depth > MAX_DEPTH:
                raise _TooDeep(event.start_mark)
        try:
            return super().compose_node(parent, index)
        finally:
            if nested:
                self.depth -= 1


def _scalar_value(text: str, tag: str):
    if tag == _NULL:
        return None
    if tag == _BOOL:
        return text.lower() == "true"
    if tag == _INT:
        if text.startswith("0o"):
            return int(text[2:], 8)
        if text.startswith("0x"):
            return int(text[2:], 16)
        return int(text, 10)
    if tag == _FLOAT:
        lowered = text.lower()
        if lowered.endswith(".inf"):
            return -math.inf if lowered.startswith("-") else math.inf
        if lowered == ".nan":
            return math.nan
        return float(text)
    return text


class _Converter:
    def __init__(self, file: str):
        self.file = file
        self.issues: list[Issue] = []
        self.count = 0
        self.active: set[int] = set()
        self.path: list[yaml.Node] = []  #: the mappings and lists being converted, outermost first
        self.too_deep = False

    def loc(self, node: yaml.Node) -> Loc:
        return Loc(self.file, node.start_mark.line + 1, node.start_mark.column + 1)

    def error(self, node: yaml.Node, message: str) -> None:
        self.issues.append(Issue(self.loc(node), "", message, kind="syntax"))

    def convert(self, node: yaml.Node) -> Node | None:
        self.count += 1
        if self.count > MAX_NODES:
            if self.count == MAX_NODES + 1:
                self.error(node, f"more than {MAX_NODES} values after expanding aliases; "
                                 "a scenario file this large is refused (is an alias nested in itself?)")
            return None
        if id(node) in self.active:
            self.error(node, "an alias refers to the mapping or list that contains it (recursive YAML)")
            return None
        if isinstance(node, yaml.ScalarNode):
            if node.tag not in (_STR, _NULL, _BOOL, _INT, _FLOAT):
                self.error(node, f"YAML tag {node.tag!r} is not allowed; scenario files hold plain data only "
                                 "(remove the tag)")
                return None
            value = _scalar_value(node.value, node.tag)
            text = node.value if node.tag != _STR and node.style is None else None
            return ScalarNode(value, self.loc(node), text=text)
        if len(self.path) >= MAX_DEPTH:
            # reached through aliases: each alias may sit deep and hold a deep tree itself
            if not self.too_deep:
                self.too_deep = True
                self.error(self.first_alias_hop(node), f"{_depth_message()} (counting the mappings and lists "
                                                       "that aliases bring in)")
            return None
        self.active.add(id(node))
        self.path.append(node)
        try:
            if isinstance(node, yaml.SequenceNode):
                if node.tag != _SEQ:
                    self.error(node, f"YAML tag {node.tag!r} is not allowed; scenario files hold plain data only")
                    return None
                items = [self.convert(item) for item in node.value]
                return SeqNode([item for item in items if item is not None], self.loc(node))
            if node.tag != _MAP:
                self.error(node, f"YAML tag {node.tag!r} is not allowed; scenario files hold plain data only")
                return None
            return self.convert_mapping(node)
        finally:
            self.active.discard(id(node))
            self.path.pop()

    def first_alias_hop(self, node: yaml.Node) -> yaml.Node:
        """The outermost collection on the path that holds an alias, where the user can fix the nesting.

        An alias refers back to an earlier anchor, so a child that starts
        before its parent came in through an alias written inside the parent.
        """
        for outer, inner in zip(self.path, self.path[1:] + [node]):
            if inner.start_mark.index < outer.start_mark.index:
                return outer
        return node

    def convert_mapping(self, node: yaml.MappingNode) -> MapNode:
        items: dict[str, Node] = {}
        key_locs: dict[str, Loc] = {}
        merged: dict[str, Node] = {}
        merged_locs: dict[str, Loc] = {}
        for key_node, value_node in node.value:
            if key_node.tag == _MERGE:
                for source in self.merge_sources(value_node):
                    for key, value in source.items.items():
                        if key not in merged:
                            merged[key] = value
                            merged_locs[key] = source.key_locs[key]
                continue
            if not isinstance(key_node, yaml.ScalarNode) or key_node.tag not in (_STR, _INT, _FLOAT, _BOOL, _NULL):
                self.error(key_node, "mapping keys must be plain strings")
                continue
            key = key_node.value
            if key_node.tag != _STR:
                self.error(key_node, f"mapping key {key} must be a string; quote it (\"{key}\")")
                continue
            if key in items:
                first = key_locs[key]
                self.error(key_node, f"duplicate key {key!r} (first defined at line {first.line}); "
                                     "YAML would silently keep only the last one — remove one of them")
                continue
            value = self.convert(value_node)
            if value is None:
                continue
            items[key] = value
            key_locs[key] = self.loc(key_node)
        for key, value in merged.items():
            if key not in items:
                items[key] = value
                key_locs[key] = merged_locs[key]
        return MapNode(items, key_locs, self.loc(node))

    def merge_sources(self, value_node: yaml.Node) -> list[MapNode]:
        sources = value_node.value if isinstance(value_node, yaml.SequenceNode) else [value_node]
        result = []
        for source in sources:
            converted = self.convert(source)
            if isinstance(converted, MapNode):
                result.append(converted)
            elif converted is not None:
                self.error(source, "a merge key '<<' takes a mapping or a list of mappings")
        return result


def load_yaml_text(text: str, file: str) -> Node | None:
    """Parse one YAML document into located nodes (``None`` for an empty document).

    Raises
    ------
    ScenarioSyntaxError
        With every problem found: syntax errors, tags, duplicate keys, size.
    """
    try:
        loader = _Loader(text)
        try:
            root = loader.get_single_node()
        finally:
            loader.dispose()
    except _TooDeep as exc:
        raise_issues([Issue(Loc(file, exc.mark.line + 1, exc.mark.column + 1), "", _depth_message(),
                            kind="syntax")])
    except yaml.reader.ReaderError as exc:
        # the reader gives a character offset, not a mark: count lines as an editor does
        line = text.count("\n", 0, exc.position) + 1
        col = exc.position - (text.rfind("\n", 0, exc.position) + 1) + 1
        code = exc.character if isinstance(exc.character, int) else ord(exc.character)
        raise_issues([Issue(Loc(file, line, col), "", f"character U+{code:04X} is not allowed in a scenario "
                            "file (control characters other than tab and line breaks are refused); remove it",
                            kind="syntax")])
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        loc = Loc(file, mark.line + 1, mark.column + 1) if mark is not None else Loc(file, 1, 1)
        problem = exc.problem or exc.context or "invalid YAML"
        context = f" ({exc.context})" if exc.context and exc.problem else ""
        raise_issues([Issue(loc, "", f"YAML syntax error: {problem}{context}", kind="syntax")])
    except yaml.YAMLError as exc:
        raise_issues([Issue(Loc(file, 1, 1), "", f"YAML error: {exc}", kind="syntax")])
    if root is None:
        return None
    converter = _Converter(file)
    node = converter.convert(root)
    raise_issues(converter.issues)
    return node


def _error(issue: Issue) -> IncludeError | ScenarioSyntaxError:
    return IncludeError([issue]) if issue.kind == "include" else ScenarioSyntaxError([issue])


def file_kind(mode: int) -> str | None:
    """What a file that is not a regular file is, for messages (None for a regular file)."""
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def read_source(path: str | os.PathLike, *, display_name: str | None = None, via: Loc | None = None,
                via_path: str = "") -> str:
    """Text of a scenario file: a regular UTF-8 file of at most :data:`MAX_FILE_BYTES` bytes.

    Problems opening the file are reported at ``via`` (the ``extends``/``include``
    entry that names it, ``via_path`` its field path; None for the top file),
    problems with its contents in the file itself.
    """
    name = display_name if display_name is not None else os.fspath(path)
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer; fstat then refuses it
        descriptor = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise _error(Issue(via, via_path, f"cannot read {name}: {exc.strerror}", kind="include"))
    with os.fdopen(descriptor, "rb") as handle:
        kind = file_kind(os.fstat(handle.fileno()).st_mode)
        if kind is not None:
            raise _error(Issue(via, via_path, f"{name} is {kind}; a scenario file is a regular .yaml file",
                               kind="include"))
        try:
            # one byte more than allowed tells an oversized file without reading all of it
            raw = handle.read(MAX_FILE_BYTES + 1)
        except OSError as exc:
            raise _error(Issue(via, via_path, f"cannot read {name}: {exc.strerror}", kind="include"))
    if len(raw) > MAX_FILE_BYTES:
        size = os.path.getsize(path)
        raise _error(Issue(Loc(name, 1, 1), "", f"file is {size} bytes; scenario files over "
                           f"{MAX_FILE_BYTES} bytes are refused (split it with include:)", kind="syntax"))
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        col = len(raw[raw.rfind(b"\n", 0, exc.start) + 1:exc.start].decode("utf-8", "replace")) + 1
        raise _error(Issue(Loc(name, line, col), "", f"file is not UTF-8 (byte {exc.start}: {exc.reason}); "
                           "save it as UTF-8", kind="syntax"))


def load_yaml_file(path: str | os.PathLike, *, display_name: str | None = None) -> Node | None:
    """Read (see :func:`read_source`) and parse a scenario file."""
    name = display_name if display_name is not None else os.fspath(path)
    return load_yaml_text(read_source(path, display_name=name), name)
