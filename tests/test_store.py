"""The results store: exact round trips, atomic publication, readers beside a writer, locks, digest."""

import json
import os
import socket
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from campaign.service import store as store_mod
from campaign.service.digest import digest
from campaign.service.store import CampaignState, ChainRecord, EvalLog, HDF5Store, MemoryStore, RunLock, StoreError


def sample_state(n_eval=5):
    state = CampaignState(
        meta={"status": "running", "name": "s", "physics_sha256": "abc", "runs": [{"workers": 2}], "elapsed_s": 1.5},
        inputs={"scenes": [("/x/scene.yaml", "name: a\n")], "targets": [("/x/t.yaml", "points: []\n")],
                "files": {"/x/d.yaml": "load: 1\n"}},
        chains=[],
    )
    rec = ChainRecord(0, 0, 0, 1, 12)
    nan = float("nan")
    rec.history = {
        "step": [0, 1], "status": ["converged", "infeasible"], "objective": [2.5, nan], "accepted": [True, False],
        "current_objective": [2.5, 2.5], "best_objective": [2.5, 2.5], "epoch": [0, 0], "wall_time": [0.1, 0.2],
        "terms.total": [2.5, nan], "n_converged": [1, 1], "n_infeasible": [0, 1],
    }
    rec.accepted = [{"step": 0, "objective": 2.5, "load": 100.0, "masks": np.arange(10.0).reshape(2, 5),
                     "path": np.linspace(0, 1, 8).reshape(4, 2)}]
    rec.best = {**rec.accepted[0], "terms": {"total": 2.5, "shape_a": 0.25}}
    rec.detail = {"nodes": np.random.default_rng(0).random((6, 2)), "cells": np.arange(6).reshape(1, 6),
                  "contact_active": np.array([[True, False]]), "step": 0, "status": "converged"}
    rec.state = {
        "version": 1, "step": 2, "current_objective": 2.5, "best_objective": float("inf"), "seed": 2**80 + 1,
        "current_terms": {}, "counts": {"converged": 1, "infeasible": 1}, "none": None,
        "masks": np.arange(10.0).reshape(2, 5), "load": np.float64(100.0),
        "history": {"status": np.array(["converged", "infeasible"]), "step": np.array([0, 1])},
        "pair": (1, 2.0),
    }
    rec.done, rec.stop_reason = True, "step budget of 2 steps reached"
    state.chains.append(rec)
    for i in range(n_eval):
        state.evaluations.append(
            eval_id=i, chain=0, step=i, status="converged" if i % 2 == 0 else "error", objective=float(i),
            used=i < 2, detail=False, worker=i % 3, t_submit=10.0 + i, t_start=10.1 + i, t_end=10.2 + i,
            message="" if i % 2 == 0 else f"RuntimeError: boom {i}",
        )
    return state


@pytest.fixture(params=["memory", "hdf5"])
def store(request, tmp_path):
    return MemoryStore() if request.param == "memory" else HDF5Store(tmp_path / "c.h5")


def assert_same(a, b):
    """Equal values of equal kinds, recursively (NaN equals NaN)."""
    if isinstance(a, dict):
        assert list(a) == list(b)
        for key in a:
            assert_same(a[key], b[key])
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b)
        for x, y in zip(a, b):
            assert_same(x, y)
    elif isinstance(a, np.ndarray):
        assert a.shape == b.shape and a.dtype.kind == b.dtype.kind
        np.testing.assert_array_equal(a, b)
    elif isinstance(a, float) and np.isnan(a):
        assert isinstance(b, float) and np.isnan(b)
    else:
        assert type(a) is type(b) and a == b, (a, b)


def test_round_trip_is_exact(store):
    state = sample_state()
    assert not store.exists()
    store.write(state)
    back = store.read()
    assert store.exists()
    assert back.meta == state.meta and back.inputs["files"] == state.inputs["files"]
    assert [tuple(x) for x in back.inputs["scenes"]] == state.inputs["scenes"]
    rec, got = state.chains[0], back.chains[0]
    for name in ("chain_id", "scene", "target", "replica", "budget", "done", "stop_reason"):
        assert getattr(got, name) == getattr(rec, name)
    assert_same(rec.state, got.state)
    assert_same(rec.best, got.best)
    assert_same(rec.detail, got.detail)
    assert_same(rec.accepted, got.accepted)
    for name, col in state.evaluations.arrays().items():
        assert_same(col, back.evaluations.arrays()[name])
    assert_same(rec.history, got.history)
    assert got.steps == 2
    assert digest(back) == digest(state)


def test_digest_ignores_timing_and_workers_but_not_results():
    base = digest(sample_state())
    timing = sample_state()
    cols = timing.evaluations.columns
    cols["worker"] = [7] * len(cols["worker"])
    cols["t_end"] = [99.0] * len(cols["t_end"])
    cols["eval_id"] = [100 + i for i in cols["eval_id"]]
    cols["message"] = ["other"] * len(cols["message"])
    timing.chains[0].history["wall_time"][1] = 123.0
    timing.meta["elapsed_s"] = 77.0
    assert digest(timing) == base
    unused = sample_state()
    unused.evaluations.columns["objective"][4] = -1.0  # a discarded speculative evaluation
    assert digest(unused) == base
    changed = sample_state()
    changed.evaluations.columns["objective"][1] = 1.0000000000000002  # a consumed one, by one ulp
    assert digest(changed) != base
    path = sample_state()
    path.chains[0].accepted[0]["path"][2, 1] += 1e-15
    assert digest(path) != base


def test_a_write_killed_midway_leaves_the_last_checkpoint(tmp_path, monkeypatch):
    s = HDF5Store(tmp_path / "c.h5")
    first = sample_state(3)
    s.write(first)

    def crash(f, state):
        f.create_dataset("half", data=np.zeros(10))
        raise KeyboardInterrupt  # the process dies while writing the temporary file

    monkeypatch.setattr(store_mod, "_write_state", crash)
    with pytest.raises(KeyboardInterrupt):
        s.write(sample_state(9))
    monkeypatch.undo()
    assert len(s.read().evaluations) == 3
    assert any(n.startswith("c.h5.tmp-") for n in os.listdir(tmp_path))
    s.remove_stale_temporaries()
    assert os.listdir(tmp_path) == ["c.h5"]


def test_readers_never_disturb_the_writer(tmp_path):
    """A separate process rewrites the store 60 times while this one reads it in a loop."""
    path = tmp_path / "live.h5"
    HDF5Store(path).write(sample_state(1))
    writer = textwrap.dedent(f"""
        import sys; sys.path.insert(0, {os.path.dirname(__file__)!r})
        from test_store import sample_state
        from campaign.service.store import HDF5Store
        s = HDF5Store({str(path)!r})
        for i in range(60):
            s.write(sample_state(200 + i))
        print("ok")
    """)
    proc = subprocess.Popen([sys.executable, "-c", writer], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "HDF5_USE_FILE_LOCKING": "TRUE"})
    sizes = set()
    while proc.poll() is None:
        with h5py.File(path, "r") as f:  # a plain reader, default HDF5 locking on
            sizes.add(len(f["evaluations/eval_id"]))
        sizes.add(len(HDF5Store(path).read().evaluations))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0 and out.strip() == "ok", err
    assert sizes <= {1} | set(range(200, 260))  # only ever a complete checkpoint


def test_wrong_schema_or_foreign_file_is_refused(tmp_path):
    s = HDF5Store(tmp_path / "c.h5")
    s.write(sample_state())
    with h5py.File(s.path, "a") as f:
        f.attrs["schema_version"] = 99
    with pytest.raises(StoreError, match="schema version 99"):
        s.read()
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = 1
    with pytest.raises(StoreError, match="not a ccm-campaign store"):
        HDF5Store(tmp_path / "other.h5").read()


def test_run_lock_refuses_a_live_writer_and_takes_over_a_dead_one(tmp_path):
    store_path = tmp_path / "c.h5"
    first = RunLock(store_path)
    first.acquire()
    with pytest.raises(StoreError, match=f"pid {os.getpid()}"):
        RunLock(store_path).acquire()
    first.release()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    with open(first.path, "w") as fh:
        json.dump({"host": socket.gethostname(), "pid": int(dead.stdout)}, fh)
    again = RunLock(store_path)
    again.acquire()
    assert json.load(open(again.path))["pid"] == os.getpid()
    again.release()
    assert not os.path.exists(again.path)


def test_eval_log_arrays_have_the_documented_dtypes():
    arrays = sample_state().evaluations.arrays()
    assert set(arrays) == set(store_mod.EVAL_COLUMNS)
    assert arrays["objective"].dtype == np.float64 and arrays["used"].dtype == bool
    assert len(EvalLog()) == 0
