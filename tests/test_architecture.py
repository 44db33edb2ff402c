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
