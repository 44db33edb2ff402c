"""The test session's own set-up: thread limits before numpy loads."""

import os
import sys


def test_thread_limits_are_set_before_numpy_loads():
    conftest = sys.modules["conftest"]
    assert conftest.NUMPY_LOADED_BEFORE_THREAD_LIMITS is False, "numpy was imported before tests/conftest.py ran"
    for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        assert os.environ.get(variable), variable
