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
