"""The layer contracts of docs/ARCHITECTURE.md ("Layers and what each may import"), checked on the source.

Every ``import`` of a railcert module in the library (module level, inside
functions, under ``TYPE_CHECKING``) is read with :mod:`ast` and resolved to the
module it names. Three rules:

1. **Downwards only.** A module imports modules of its own layer or below
   (core < models < application < top), and inside the models layer the
   sensors never import the world builder or the detectors, the world builder
   never imports sensors or detectors, and the detectors never import the world
   builder.
2. **No imports inside functions** except those that defer an optional or heavy
   dependency or break a cycle, each saying so in a comment on its line.
3. **No cycles** among the module-level imports.

An equivalent of ``import-linter``'s layers and independence contracts, written
out because setuptools' ``package-dir`` mapping (``railcert.harness`` is the
folder ``harness/``) is not a layout grimp can walk.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Import name of each top-level folder (pyproject.toml ``[tool.setuptools.package-dir]``).
FOLDERS = {"railcert": "railcert", "harness": "railcert.harness", "sensors": "railcert.sensors",
           "detectors": "railcert.detectors", "reports": "railcert.reports"}

CORE, MODELS, APPLICATION, TOP = 0, 1, 2, 3
LAYER_NAMES = {CORE: "core", MODELS: "models", APPLICATION: "application", TOP: "top"}

#: Module prefixes and their layer; the longest matching prefix wins.
LAYERS = {
    "railcert.harness": CORE,  # the package itself; its __init__ re-exports core only
    "railcert.harness.errors": CORE, "railcert.harness.frames": CORE, "railcert.harness.fileio": CORE,
    "railcert.harness.images": CORE, "railcert.harness.memo": CORE,
    "railcert.harness.catalog": CORE, "railcert.harness.registry": CORE, "railcert.harness.outcomes": CORE,
    "railcert.harness.identity": CORE,
    "railcert.harness.results_schema": CORE, "railcert.harness.scene": CORE,
    "railcert.harness.sensor_model": CORE, "railcert.harness.scenario": CORE, "railcert.harness.expand": CORE,
    "railcert.harness.world": MODELS, "railcert.harness.motion": MODELS,
    "railcert.harness.blender": MODELS,  # the Blender worker's protocol, client and worker-side requests
    "railcert.sensors": MODELS, "railcert.detectors": MODELS,
    # determinism reads the engines' JIT (Mitsuba/Dr.Jit) to pin it: above the engines
    "railcert.harness.determinism": APPLICATION, "railcert.harness.evaluate": APPLICATION, "railcert.harness.runner": APPLICATION,
    "railcert.harness.campaign": APPLICATION, "railcert.harness.executor": APPLICATION,
    "railcert.harness.executors": APPLICATION, "railcert.harness.ray_executor": APPLICATION,
    "railcert.harness.caserun": APPLICATION,
    "railcert.harness.rundir": APPLICATION, "railcert.harness.loop": APPLICATION,
    "railcert.harness.scan": APPLICATION, "railcert.harness.scan_slices": APPLICATION,
    "railcert.harness.track_eval": APPLICATION,
    "railcert.harness.junit": APPLICATION, "railcert.harness.labels": APPLICATION,
    "railcert.harness.bundle": APPLICATION, "railcert.harness.toolcheck": APPLICATION,
    "railcert.harness.history": APPLICATION, "railcert.harness.search": APPLICATION, "railcert.harness.openlabel": APPLICATION,
    "railcert.harness.calibration": APPLICATION, "railcert.reports": APPLICATION, "railcert.results": APPLICATION,
    "railcert.harness.cli": TOP, "railcert.harness.pytest_plugin": TOP, "railcert.__main__": TOP,
}

#: Inside the models layer: (importer prefix, forbidden prefix).
INDEPENDENT = (
    ("railcert.sensors", "railcert.harness.world"),
    ("railcert.sensors", "railcert.harness.motion"),
    ("railcert.sensors", "railcert.detectors"),
    ("railcert.harness.world", "railcert.sensors"),
    ("railcert.harness.world", "railcert.detectors"),
    ("railcert.detectors", "railcert.harness.world"),
)

#: Words that say why an import is inside a function (rule 2), in its trailing comment.
DEFERRAL_WORDS = ("heavy", "optional", "cycle", "lazy", "only when", "defer")


@dataclass(frozen=True)
class ImportSite:
    importer: str
    target: str
    path: str
    line: int
    in_function: bool
    comment: str


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    parts = FOLDERS[parts[0]].split(".") + parts[1:]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _library_files() -> list[Path]:
    files = []
    for folder in FOLDERS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT).parts
            if "tests" in rel or path.name in ("conftest.py", "testing.py") or "templates" in rel:
                continue
            files.append(path)
    return files


def _all_modules() -> set[str]:
    return {_module_name(path) for path in _library_files()} | {
        _module_name(path) for folder in FOLDERS for path in (ROOT / folder).rglob("testing.py")}


def _trailing_comment(lines: list[str], node: ast.stmt) -> str:
    """The comments on the import's lines (a multi-line import may carry it on any of them)."""
    text = []
    for line in lines[node.lineno - 1:(node.end_lineno or node.lineno)]:
        if "#" in line:
            text.append(line.split("#", 1)[1].strip())
    return " ".join(text)


def import_sites() -> list[ImportSite]:
    """Every import of a railcert module in the library, resolved to the module it names."""
    modules = _all_modules()
    sites = []
    for path in _library_files():
        importer = _module_name(path)
        package = importer if path.name == "__init__.py" else importer.rpartition(".")[0]
        source = path.read_text(encoding="utf-8")
        lines = source.splitlines()

        def visit(node: ast.AST, in_function: bool) -> None:
            for child in ast.iter_child_nodes(node):
                nested = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
                targets: list[str] = []
                if isinstance(child, ast.ImportFrom):
                    if child.level:
                        base = package.split(".")[:len(package.split(".")) - (child.level - 1)]
                        origin = ".".join(base + ([child.module] if child.module else []))
                    else:
                        origin = child.module or ""
                    for alias in child.names:
                        candidate = f"{origin}.{alias.name}"
                        targets.append(candidate if candidate in modules else origin)
                elif isinstance(child, ast.Import):
                    targets = [alias.name for alias in child.names]
                for target in dict.fromkeys(targets):  # one site per module, however many names
                    if target.startswith("railcert"):
                        sites.append(ImportSite(importer, target, str(path.relative_to(ROOT)), child.lineno,
                                                in_function, _trailing_comment(lines, child)))
                visit(child, nested)

        visit(ast.parse(source, filename=str(path)), False)
    return sites


def layer_of(module: str) -> int | None:
    best = None
    for prefix, layer in LAYERS.items():
        if (module == prefix or module.startswith(prefix + ".")) and (best is None or len(prefix) > len(best[0])):
            best = (prefix, layer)
    return None if best is None else best[1]


def _under(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def _is_testing(module: str) -> bool:
    return module.endswith(".testing")


def test_every_library_module_has_a_layer():
    unplaced = sorted(m for m in _all_modules() if layer_of(m) is None and m != "railcert" and not _is_testing(m))
    assert not unplaced, ("modules without a layer (add them to LAYERS here and to docs/ARCHITECTURE.md): "
                          + ", ".join(unplaced))


def layer_violations() -> list[str]:
    problems = []
    for site in import_sites():
        if site.target == "railcert" or _is_testing(site.importer):
            continue  # the root package (its __version__) is loaded by every import anyway
        source, target = layer_of(site.importer), layer_of(site.target)
        if source is None or target is None:
            continue
        if target > source:
            problems.append(f"{site.path}:{site.line}: {site.importer} ({LAYER_NAMES[source]}) imports "
                            f"{site.target} ({LAYER_NAMES[target]}): layers import downwards only")
            continue
        for importer_prefix, forbidden in INDEPENDENT:
            if _under(site.importer, importer_prefix) and _under(site.target, forbidden):
                problems.append(f"{site.path}:{site.line}: {site.importer} imports {site.target}: "
                                f"{importer_prefix} must not import {forbidden}")
    return problems


def test_layers_import_downwards_only():
    problems = layer_violations()
    assert not problems, f"{len(problems)} upward or sideways imports:\n" + "\n".join(problems)


def deferred_import_violations() -> list[str]:
    return [f"{site.path}:{site.line}: import of {site.target} inside a function without a comment saying why "
            f"(heavy/optional dependency or cycle): move it to the top of the module or say why"
            for site in import_sites()
            if site.in_function and not any(word in site.comment.lower() for word in DEFERRAL_WORDS)]


def test_imports_inside_functions_say_why():
    problems = deferred_import_violations()
    assert not problems, f"{len(problems)} unexplained imports inside functions:\n" + "\n".join(problems)


def import_cycles() -> list[list[str]]:
    """Strongly connected components (more than one module) of the module-level import graph."""
    graph: dict[str, set[str]] = {}
    for site in import_sites():
        if not site.in_function and site.target != site.importer:
            graph.setdefault(site.importer, set()).add(site.target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []
    counter = [0]

    def connect(node: str) -> None:  # Tarjan's algorithm
        index[node] = low[node] = counter[0]
        counter[0] += 1
        stack.append(node)
        on_stack.add(node)
        for successor in graph.get(node, ()):
            if successor not in index:
                connect(successor)
                low[node] = min(low[node], low[successor])
            elif successor in on_stack:
                low[node] = min(low[node], index[successor])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            connect(node)
    return components


def test_no_import_cycles():
    # a package's __init__ that re-exports a submodule which imports the package back is a cycle too
    cycles = import_cycles()
    assert not cycles, "module-level import cycles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_the_checker_sees_what_it_checks():
    sites = import_sites()
    assert len(sites) > 300
    assert any(s.importer == "railcert.harness.campaign" and s.target == "railcert.harness.runner" for s in sites)
    assert layer_of("railcert.sensors.lidar.velodyne") == MODELS
    assert layer_of("railcert.harness.scenario.world_schema") == CORE
    assert layer_of("railcert.harness.cli.run") == TOP
