"""Reading a scenario file and everything it ``extends`` or ``include``\\ s, merged into one tree.

Every file is read inside the scenario root (:func:`scenario_root_of`, after
resolving symlinks), starts with its format version ``railcert: 1``, and is
parsed with locations (:mod:`railcert.harness.scenario.yamlload`).  Parents
merge key by key, the including file last; a problem in any file is recorded
as an :class:`~railcert.harness.errors.Issue` where the file is named, and
loading goes on with the other files, so one run reports them all.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

from railcert.harness import catalog
from railcert.harness.errors import IncludeError, Issue, Loc, ScenarioError
from railcert.harness.scenario.nodes import MapNode, Node, ScalarNode, SeqNode, to_python
from railcert.harness.scenario.schema import describe
from railcert.harness.scenario.yamlload import file_kind, load_yaml_text, read_source

__all__ = ["MAX_INCLUDE_DEPTH", "IncludeTree", "load_tree", "display_path", "scenario_root_of"]

#: Longest chain of files including each other (a campaign, its rig, the rig's track, ...).
MAX_INCLUDE_DEPTH = 32
#: The first line of a scenario file that is not blank, a comment or ``---``: the format version (the
#: key may be quoted, and a file written as one flow mapping starts ``{railcert: 1, ...``).
_HEADER = re.compile(r"(?:\{[ \t]*)?(?P<q>[\"']?)railcert(?P=q)[ \t]*:(?:[ \t]|$)")
_SKIPPED_LINE = re.compile(r"[ \t]*(?:#.*)?|---[ \t]*(?:#.*)?|%.*")
#: The keys that name other files; they are not part of the merged tree.
_INCLUDE_KEYS = ("extends", "include")
#: How a file named by extends/include may be placed (the end of the root message).
_INSIDE_ROOT = "extends/include name files inside the scenario root, the top file's folder"


def display_path(path: str) -> str:
    """How a file is named in messages: relative to the working directory when inside it."""
    absolute = os.path.abspath(path)
    relative = os.path.relpath(absolute)
    return absolute if relative.startswith("..") else relative


def _inside(path: str, root: str) -> bool:
    return os.path.commonpath([path, root]) == root


def scenario_root_of(path: str | os.PathLike, scenario_root: str | os.PathLike | None = None) -> str:
    """The resolved folder no ``extends``/``include`` may leave: ``scenario_root``, else the file's folder.

    Raises
    ------
    IncludeError
        ``scenario_root`` is not a directory, or the file lies outside it.
    """
    absolute = os.path.realpath(os.fspath(path))
    if scenario_root is None:
        return os.path.dirname(absolute)
    root = os.path.realpath(os.fspath(scenario_root))
    if not os.path.isdir(root):
        raise IncludeError([Issue(None, "", f"scenario root {display_path(os.fspath(scenario_root))} is not a "
                                  "directory (--scenario-root takes the folder that holds the scenario files)",
                                  kind="include")])
    if not _inside(absolute, root):
        raise IncludeError([Issue(None, "", f"{display_path(os.fspath(path))} is outside the scenario root "
                                  f"{display_path(root)}; the scenario root must hold the scenario file",
                                  kind="include")])
    return root


@dataclass
class IncludeTree:
    """What loading a file and everything it includes collects."""

    root: str                                  #: resolved scenario root: no file outside it is read
    issues: list[Issue] = field(default_factory=list)
    files: list[str] = field(default_factory=list)
    base_dirs: dict[str, str] = field(default_factory=dict)
    incomplete: bool = False                   #: some file could not be merged (its issues say why)


def load_tree(path: str, stack: tuple[str, ...], tree: IncludeTree, via: Loc | None,
              via_path: str = "") -> MapNode | None:
    """Merged tree of ``path`` and its includes, or None after recording at least one issue.

    Parameters
    ----------
    path : str
        The file, relative to the working directory or absolute.
    stack : tuple of str
        Resolved paths of the files that include it, outermost first (cycles and depth are checked on it).
    tree : IncludeTree
        Where the issues, the files read and their folders are collected.
    via : Loc or None
        Where the including file names ``path`` (None: the top file).
    via_path : str
        The field that names it (``include[1]='rig.yaml'``), for messages.
    """
    result = _load_file(path, stack, tree, via, via_path)
    if result is None:
        tree.incomplete = True
        if not tree.issues:  # every path to None records its reason; a silent drop would run a different campaign
            raise AssertionError(f"{path} was not loaded and no issue says why")
    return result


def _load_file(path: str, stack: tuple[str, ...], tree: IncludeTree, via: Loc | None,
               via_path: str) -> MapNode | None:
    # symlinks are resolved before any check, so a link cannot lead out of the scenario root
    absolute = os.path.realpath(path)
    name = display_path(path)
    refusal = _refusal(path, absolute, name, stack, tree.root, via, via_path)
    if refusal is not None:
        tree.issues.append(refusal)
        return None
    root = _parse(absolute, name, tree, via, via_path)
    if root is None:
        return None
    parents = _parents(root, os.path.dirname(absolute), stack + (absolute,), tree)
    merged: Node | None = None
    for parent in parents:
        merged = parent if merged is None else _merge(merged, parent)
    own = MapNode({k: v for k, v in root.items.items() if k not in _INCLUDE_KEYS},
                  {k: v for k, v in root.key_locs.items() if k not in _INCLUDE_KEYS}, root.loc)
    result = own if merged is None else _merge(merged, own)
    _check_version(root, tree.issues)
    return result  # type: ignore[return-value]


def _refusal(path: str, absolute: str, name: str, stack: tuple[str, ...], scenario_root: str, via: Loc | None,
             via_path: str) -> Issue | None:
    """Why the file is not read at all: outside the root, in a cycle, too deep, missing, not a regular file."""
    if via is not None and not _inside(absolute, scenario_root):
        shown = display_path(absolute)
        resolved = "" if path == absolute else f" (resolves to {shown})"
        root_shown = display_path(scenario_root) if display_path(scenario_root) != "." else scenario_root
        return Issue(via, via_path, f"is outside the scenario root {root_shown}{resolved}; "
                     f"{_INSIDE_ROOT} (move the file there, or widen the root: --scenario-root DIR)", kind="include")
    if absolute in stack:
        chain = " -> ".join(display_path(p) for p in stack + (absolute,))
        return Issue(via, via_path, f"include cycle: {chain}", kind="include")
    if len(stack) >= MAX_INCLUDE_DEPTH:
        return Issue(via, via_path, f"more than {MAX_INCLUDE_DEPTH} files include each other in one chain; "
                     "flatten the includes", kind="include")
    try:
        info = os.stat(absolute)
    except FileNotFoundError:
        return Issue(via, via_path, f"file not found: {name} (paths are relative to the including file)",
                     kind="include")
    except OSError as exc:
        return Issue(via, via_path, f"cannot read {name}: {exc.strerror}", kind="include")
    kind = file_kind(info.st_mode)
    if kind is not None:
        return Issue(via, via_path, f"{name} is {kind}; {'extends/include name' if via else 'give'} "
                     "a scenario .yaml file", kind="include")
    return None


def _parse(absolute: str, name: str, tree: IncludeTree, via: Loc | None, via_path: str) -> MapNode | None:
    """The file's own mapping (recorded among the files read), or None after recording why it has none."""
    issues = tree.issues
    try:
        text = read_source(absolute, display_name=name, via=via, via_path=via_path)
        header = _header_issue(text, name, via, via_path)
        if header is not None:
            issues.append(header)
            return None
        root = load_yaml_text(text, name)
    except ScenarioError as exc:  # keep its issues, go on with the other files
        issues.extend(exc.issues)
        return None
    if absolute not in tree.files:
        tree.files.append(absolute)
    tree.base_dirs[name] = os.path.dirname(absolute)
    if root is None:
        issues.append(Issue(Loc(name, 1, 1), "", "the file is empty; a scenario starts with 'railcert: 1'",
                            kind="schema"))
        return None
    if not isinstance(root, MapNode):
        issues.append(Issue(root.loc, "", "a scenario file is a mapping of keys (railcert, campaign, world, ...)",
                            kind="schema"))
        return None
    return root


def _header_issue(text: str, name: str, via: Loc | None, via_path: str) -> Issue | None:
    """A file that does not start with ``railcert:`` is refused before it is parsed.

    Parsing an arbitrary file (``extends: notes.txt``) would echo its lines as
    unknown keys; this message quotes nothing of it.  An included file is
    reported where it is named, the top file in itself.  A file holding only
    comments is left to the parser (it reports the empty file).
    """
    later = None
    first = None
    for number, line in enumerate(text.lstrip("\ufeff").split("\n"), start=1):
        line = line.rstrip("\r")
        if _SKIPPED_LINE.fullmatch(line):
            continue
        if first is None:
            first = number
            if _HEADER.match(line):
                return None
        elif _HEADER.match(line):
            later = number
            break
    if first is None:
        return None
    if via is not None:
        where = f"line {later}, after line {first}" if later is not None else "it is missing"
        return Issue(via, via_path, f"{name} is not a scenario file: it does not start with the format version "
                     f"'railcert: 1' ({where}); extends/include name scenario files, and every one, shared ones "
                     "too, starts with 'railcert: 1'", kind="include")
    if later is not None:
        return Issue(Loc(name, later, 1), "railcert", "the format version must be the first key of a scenario "
                     f"file (line {first} comes before it); move 'railcert: 1' to the top (comments may precede it)",
                     kind="schema")
    return Issue(Loc(name, first, 1), "railcert", "required key 'railcert' is missing: every scenario file, "
                 "including shared ones, starts with the format version 'railcert: 1'", kind="schema")


def _valid_path(text: str) -> bool:
    if "\0" in text:
        return False
    try:
        os.fsencode(text)
    except UnicodeEncodeError:
        return False
    return True


def _parents(root: MapNode, directory: str, stack: tuple[str, ...], tree: IncludeTree) -> list[MapNode]:
    """The merged trees of the files ``extends`` and ``include`` name, in that order (bad entries recorded)."""
    issues = tree.issues
    parents: list[MapNode] = []
    for key in _INCLUDE_KEYS:
        node = root.items.get(key)
        if node is None:
            continue
        listed = isinstance(node, SeqNode) and key == "include"
        entries = node.items if listed else [node]
        for index, entry in enumerate(entries):
            where = f"{key}[{index}]" if listed else key
            if not isinstance(entry, ScalarNode) or not isinstance(entry.value, str) or not entry.value:
                rule = "a file path" if key == "extends" else "a file path or a list of file paths"
                issues.append(Issue(entry.loc, where, f"{key} takes {rule} (relative to this file)", kind="include"))
                continue
            if not _valid_path(entry.value):
                issues.append(Issue(entry.loc, f"{where}={describe(entry.value)}", "is not a file path: it holds a "
                                    "NUL character or an unpaired surrogate (\\uD800-\\uDFFF)", kind="include"))
                continue
            child = load_tree(os.path.join(directory, entry.value), stack, tree, entry.loc,
                              f"{where}={describe(entry.value)}")
            if child is not None:
                parents.append(child)
    return parents


def _merge(base: Node, override: Node) -> Node:
    """Deep merge: mappings merge key by key, anything else is replaced by the override."""
    if isinstance(base, MapNode) and isinstance(override, MapNode):
        items = dict(base.items)
        key_locs = dict(base.key_locs)
        for key, value in override.items.items():
            items[key] = _merge(items[key], value) if key in items else value
            key_locs[key] = override.key_locs[key]
        return MapNode(items, key_locs, override.loc, override.origin)
    return override


def _check_version(root: MapNode, issues: list[Issue]) -> None:
    """Each file states a format version this release reads, so a fragment is never read under other rules."""
    version = root.items.get("railcert")
    if version is None:
        issues.append(Issue(root.loc, "railcert", "required key 'railcert' is missing: every scenario file, "
                            "including shared ones, starts with the format version 'railcert: 1'", kind="schema"))
    elif not (isinstance(version, ScalarNode) and isinstance(version.value, int)
              and not isinstance(version.value, bool) and version.value in catalog.FORMAT_VERSIONS):
        issues.append(Issue(version.loc, f"railcert={describe(to_python(version))}",
                            f"unsupported format version; this railcert reads "
                            f"{', '.join(map(str, catalog.FORMAT_VERSIONS))}", kind="schema"))
