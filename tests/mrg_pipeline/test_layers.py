"""The import graph: the engine (mrg_pipeline/) at the bottom with no arrow up into plugins/, and no
import cycle between the engine's modules and the plugin packages (each ``plugins.<family>`` one
unit: what its modules import of each other is the package's own affair). Read from the source
(AST), every import statement counted, the ones inside functions included: a lazy import back up
is still an arrow back up."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("mrg_pipeline", "plugins")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    return {module_name(p): p for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))}


def imported_modules(name: str, path: Path, known: set[str]) -> set[str]:
    """The project modules ``name`` imports: for ``from a.b import c`` the module ``a.b.c`` when
    that is a module, else ``a.b``; relative imports resolved against the module's package."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # `import plugins.io.readers` names the module itself
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def import_graph() -> dict[str, set[str]]:
    modules = project_modules()
    known = set(modules)
    return {name: imported_modules(name, path, known) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in sorted(graph[node]):
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_the_engine_imports_no_plugin():
    graph = import_graph()
    upward = {name: sorted(t for t in targets if t.split(".")[0] == "plugins")
              for name, targets in graph.items() if name.split(".")[0] == "mrg_pipeline"}
    assert {name: targets for name, targets in upward.items() if targets} == {}


def unit(module: str) -> str:
    """An engine module, or the plugin package (``plugins.io``) a plugin module belongs to."""
    parts = module.split(".")
    return module if parts[0] == "mrg_pipeline" else ".".join(parts[:2])


def unit_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    units: dict[str, set[str]] = {}
    for name, targets in graph.items():
        units.setdefault(unit(name), set()).update(unit(t) for t in targets if unit(t) != unit(name))
    return units


def test_no_import_cycle():
    assert cycles(unit_graph(import_graph())) == []


def test_the_scan_sees_imports_of_every_kind(tmp_path):
    """The checks above cannot pass by reading nothing: a top-level, a relative and a lazy import
    each make an arrow, and two modules importing each other are a cycle."""
    package = tmp_path / "mrg_pipeline"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("from . import b\n")
    (package / "b.py").write_text("def f():\n    from plugins.x import y\n    import mrg_pipeline.a\n")
    (tmp_path / "plugins").mkdir()
    (tmp_path / "plugins" / "__init__.py").write_text("")
    (tmp_path / "plugins" / "x.py").write_text("y = 1\n")
    global ROOT
    saved, ROOT = ROOT, tmp_path
    try:
        graph = import_graph()
    finally:
        ROOT = saved
    assert graph["mrg_pipeline.a"] == {"mrg_pipeline.b"}
    assert graph["mrg_pipeline.b"] == {"plugins.x", "mrg_pipeline.a"}
    assert cycles(graph) == [["mrg_pipeline.a", "mrg_pipeline.b"]]
    assert cycles(unit_graph(graph)) == [["mrg_pipeline.a", "mrg_pipeline.b"]]
    assert unit_graph({"plugins.x.a": {"plugins.x.b"}, "plugins.x.b": {"plugins.x.a"}}) == {"plugins.x": set()}


LIBRARIES = ("plugins.lib", "plugins.synth")


def test_the_libraries_import_no_stage_package():
    """plugins/lib and plugins/synth sit between the engine and the stages: they import the engine
    and the libraries only, and register nothing."""
    graph = import_graph()
    library = {name: sorted(t for t in targets if t.startswith("plugins.") and unit(t) not in LIBRARIES)
               for name, targets in graph.items() if unit(name) in LIBRARIES}
    assert library and {name: targets for name, targets in library.items() if targets} == {}
    assert not {name for name in registering_modules() if unit(name) in LIBRARIES}


REGISTERING_DECORATORS = {"stage", "section_application", "run_file_finaliser"}


def registering_modules() -> set[str]:
    """The plugin modules whose top level applies @stage, @section_application or @run_file_finaliser."""
    found = set()
    for name, path in project_modules().items():
        if not name.startswith("plugins"):
            continue
        for node in ast.parse(path.read_text()).body:
            for decorator in getattr(node, "decorator_list", []):
                call = decorator.func if isinstance(decorator, ast.Call) else decorator
                if getattr(call, "id", getattr(call, "attr", None)) in REGISTERING_DECORATORS:
                    found.add(name)
    return found


def test_one_registration_list():
    """plugins/__init__.py's STAGE_MODULES names exactly the modules that register something, and no
    family package's __init__ imports one of them (registration is that list, nothing else)."""
    import plugins

    assert sorted(plugins.STAGE_MODULES) == sorted(registering_modules())
    graph = import_graph()
    inits = {name: sorted(graph[name] & set(plugins.STAGE_MODULES)) for name, path in project_modules().items()
             if path.name == "__init__.py" and name not in ("plugins", *plugins.STAGE_MODULES)}
    assert {name: targets for name, targets in inits.items() if targets} == {}
