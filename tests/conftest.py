"""Shared fixtures and helpers for the test suite."""

# Tests must not fight over the two cores with threaded BLAS. The thread pools are
# sized when numpy (its BLAS) and numba load, so this comes before any import: pytest
# imports this file before any test module, and nothing above has imported numpy.
import os
import sys

NUMPY_LOADED_BEFORE_THREAD_LIMITS = "numpy" in sys.modules
for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import pytest  # noqa: E402

from helpers import config_path  # noqa: E402


@pytest.fixture(scope="session")
def paper_scene():
    from solver import Scene

    return Scene.from_yaml(config_path("scenes", "paper2016.yaml"))


@pytest.fixture(scope="session")
def small_scene():
    from solver import Scene

    return Scene.from_yaml(config_path("scenes", "small.yaml"))
