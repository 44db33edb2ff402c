"""Shared fixtures and helpers for the test suite."""

import os

import pytest

from helpers import config_path

# Tests must not fight over the two cores with threaded BLAS.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

@pytest.fixture(scope="session")
def paper_scene():
    from solver import Scene

    return Scene.from_yaml(config_path("scenes", "paper2016.yaml"))


@pytest.fixture(scope="session")
def small_scene():
    from solver import Scene

    return Scene.from_yaml(config_path("scenes", "small.yaml"))
