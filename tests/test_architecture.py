"""The layering of docs/architecture.md, checked on the source (imports at any depth)."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: package folder -> module prefixes it must never import
FORBIDDEN = {
    "solver": ("campaign", "mpi4py", "h5py", "matplotlib"),
    "campaign/search": ("campaign.service", "campaign.studies", "campaign.report", "campaign.cli",
                        "mpi4py", "h5py", "matplotlib", "time", "socket"),
    "campaign/service": ("campaign.studies", "campaign.report", "campaign.cli", "matplotlib"),
    "campaign/studies": ("campaign.report", "campaign.cli", "mpi4py", "h5py"),
    "campaign/report": ("campaign.cli", "mpi4py"),
}


def _imports(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_never_imports_what_its_layer_forbids(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"{package} has no modules"
    bad = [f"{f.relative_to(ROOT)} imports {name}"
           for f in files for name in _imports(f)
           if any(name == p or name.startswith(p + ".") for p in FORBIDDEN[package])]
    assert not bad, "\n".join(bad)


def test_no_relative_imports_outside_solver():
    """campaign/ uses absolute imports, so a moved module cannot silently pick up a sibling."""
    bad = []
    for f in sorted((ROOT / "campaign").rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                bad.append(f"{f.relative_to(ROOT)}:{node.lineno}")
    assert not bad, bad


def test_the_layering_check_can_fail(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    import h5py.x\n    from campaign.cli import main\n")
    assert set(_imports(probe)) == {"h5py.x", "campaign.cli"}


def _module_graph(root, packages):
    """Module name -> the project modules it imports (any depth, relative imports resolved)."""
    def name_of(f):
        parts = list(f.relative_to(root).with_suffix("").parts)
        return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)

    files = {name_of(f): f for package in packages for f in sorted((root / package).rglob("*.py"))}
    graph = {}
    for name, f in files.items():
        package = name if f.name == "__init__.py" else name.rpartition(".")[0]
        imported = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                imported.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: package.count(".") + 2 - node.level]
                    base = ".".join(anchor + ([base] if base else []))
                if node.module:  # `from . import x` needs only the submodule x
                    imported.add(base)
                imported.update(f"{base}.{alias.name}" for alias in node.names)
        graph[name] = sorted(imported & set(files) - {name})
    return graph


def _cycle(graph):
    """One import cycle as a list of modules, or None."""
    state, trail = {}, []

    def visit(module):
        state[module] = "open"
        trail.append(module)
        for dependency in graph[module]:
            if state.get(dependency) == "open":
                return trail[trail.index(dependency):] + [dependency]
            if dependency not in state and (found := visit(dependency)):
                return found
        state[module] = "done"
        trail.pop()
        return None

    for module in graph:
        if module not in state and (found := visit(module)):
            return found
    return None


def test_no_import_cycle_in_solver_or_campaign():
    """Imports inside functions count too: a lazy import is still a cycle of the design."""
    cycle = _cycle(_module_graph(ROOT, ("solver", "campaign")))
    assert cycle is None, " -> ".join(cycle)


def test_the_cycle_check_can_fail(tmp_path):
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("from . import b\n")
    (package / "b.py").write_text("def f():\n    from .c import g\n")
    (package / "c.py").write_text("from pkg.a import x\n")
    graph = _module_graph(tmp_path, ("pkg",))
    assert graph["pkg.a"] == ["pkg.b"] and graph["pkg.b"] == ["pkg.c"]
    assert _cycle(graph) == ["pkg.a", "pkg.b", "pkg.c", "pkg.a"]


#: The layers of the numerical core, lowest first (docs/architecture.md, "Inside solver/"):
#: a module of ``solver/`` imports only modules of its own layer or of the layers before
#: it. Each layer is a subpackage ``solver/<layer>/``; the last, the top, is the module
#: ``solver/analysis.py``, and the package ``solver`` itself (the public API) stands above all.
SOLVER_LAYERS = ("inputs", "geometry", "mechanics", "contact", "stepping", "analysis")


def _rank(module, layers):
    """Index of a module's layer in ``layers``: the package itself stands above all, a
    module outside every layer has None."""
    parts = module.split(".")
    if len(parts) == 1:
        return len(layers)
    return layers.index(parts[1]) if parts[1] in layers else None


def _layer_name(module, layers):
    rank = _rank(module, layers)
    return "no layer" if rank is None else layers[rank] if rank < len(layers) else "public API"


def _upward_imports(graph, layers):
    """'a (layer) imports b (layer)' for every import of a module of a higher layer than the
    importer's (modules outside every layer are left to :func:`_outside_the_layers`)."""
    ranked = {module: _rank(module, layers) for module in graph}
    return [f"{module} ({_layer_name(module, layers)}) imports {dependency} ({_layer_name(dependency, layers)})"
            for module, dependencies in sorted(graph.items()) if ranked[module] is not None
            for dependency in dependencies
            if ranked[dependency] is not None and ranked[dependency] > ranked[module]]


def _outside_the_layers(root, package, layers):
    """Modules of ``package`` that are neither in a layer subpackage, nor the top layer's
    module, nor the package's own ``__init__.py``."""
    *below, top = layers
    allowed = {f"{package}/__init__.py", f"{package}/{top}.py"}
    bad = []
    for f in sorted((root / package).rglob("*.py")):
        relative = f.relative_to(root).as_posix()
        parts = f.relative_to(root / package).parts
        in_layer = len(parts) >= 2 and parts[0] in below
        if relative not in allowed and not in_layer:
            bad.append(relative)
    bad += [f"{package}/{layer}/__init__.py (missing)" for layer in below
            if not (root / package / layer / "__init__.py").is_file()]
    return bad


def test_every_solver_module_lives_in_a_layer():
    assert not (ROOT / "solver" / "analysis").exists(), "the top layer is the module solver/analysis.py"
    bad = _outside_the_layers(ROOT, "solver", SOLVER_LAYERS)
    assert not bad, "not in a layer of SOLVER_LAYERS:\n" + "\n".join(bad)


def test_solver_layers_import_only_their_own_layer_or_those_below():
    """Imports inside functions count too: a lazy upward import still inverts the layers."""
    graph = _module_graph(ROOT, ("solver",))
    empty = set(SOLVER_LAYERS) - {_layer_name(module, SOLVER_LAYERS) for module in graph}
    assert not empty, f"layers without modules: {sorted(empty)}"
    bad = _upward_imports(graph, SOLVER_LAYERS)
    assert not bad, "\n".join(bad)


def test_the_layer_checks_can_fail(tmp_path):
    package = tmp_path / "pkg"
    for layer in ("low", "high"):
        (package / layer).mkdir(parents=True)
        (package / layer / "__init__.py").write_text("")
    (package / "__init__.py").write_text("from .top import run\n")
    (package / "top.py").write_text("from .high.b import g\n")
    (package / "high" / "b.py").write_text("from ..low.a import f\n")
    (package / "low" / "a.py").write_text("def f():\n    from ..high import b\n")
    (package / "stray.py").write_text("")
    layers = ("low", "high", "top")
    graph = _module_graph(tmp_path, ("pkg",))
    assert _upward_imports(graph, layers) == ["pkg.low.a (low) imports pkg.high (high)",
                                              "pkg.low.a (low) imports pkg.high.b (high)"]
    assert _outside_the_layers(tmp_path, "pkg", layers) == ["pkg/stray.py"]
    (package / "low" / "a.py").write_text("from . import c\n")
    (package / "low" / "c.py").write_text("def f():\n    import pkg\n")
    graph = _module_graph(tmp_path, ("pkg",))
    assert _upward_imports(graph, layers) == ["pkg.low.c (low) imports pkg (public API)"]
