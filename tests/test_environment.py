"""The test session's own set-up: thread limits before numpy loads."""

import os
import sys


def test_thread_limits_are_set_before_numpy_loads():
    conftest = sys.modules["conftest"]
    assert conftest.NUMPY_LOADED_BEFORE_THREAD_LIMITS is False, "numpy was imported before tests/conftest.py ran"
    for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        assert os.environ.get(variable), variable


def _lock():
    """{normalised name: version} of requirements.lock (every line a ``name==version`` pin)."""
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    pins = {}
    for line in open(os.path.join(root, "requirements.lock")):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        req = Requirement(line)
        spec = list(req.specifier)
        assert len(spec) == 1 and spec[0].operator == "==", f"requirements.lock: {line!r} is not an exact pin"
        pins[canonicalize_name(req.name)] = spec[0].version
    return root, pins


def test_lock_file_pins_every_declared_dependency_within_its_range():
    """requirements.lock (the versions of the documented digests) fits pyproject.toml."""
    import pytest

    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11, the lock's own Python

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    root, pins = _lock()
    project = tomllib.load(open(os.path.join(root, "pyproject.toml"), "rb"))["project"]
    declared = project["dependencies"] + project["optional-dependencies"]["test"]
    for text in declared:
        req = Requirement(text)
        if req.marker is not None and not req.marker.evaluate({"sys_platform": "linux"}):
            continue
        name = canonicalize_name(req.name)
        assert name in pins, f"requirements.lock has no pin for {req.name}"
        assert req.specifier.contains(pins[name], prereleases=True), f"{req.name}=={pins[name]} is outside {text!r}"
    for transitive in ("llvmlite",):  # decides numba's round-off
        assert transitive in pins
