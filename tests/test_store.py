"""The results store: exact round trips, appended checkpoints, kill -9, readers beside a writer, locks, digest."""

import copy
import json
import math
import os
import random
import socket
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from campaign.service import scheduler
from campaign.service import journal, store_codec, store_head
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
    expected = copy.deepcopy(state)
    assert not store.exists()
    store.write(state)
    back = store.read()
    assert store.exists()
    assert back.meta == {**expected.meta, "n_evaluations": 5} and back.inputs["files"] == expected.inputs["files"]
    assert [tuple(x) for x in back.inputs["scenes"]] == expected.inputs["scenes"]
    rec, got = expected.chains[0], back.chains[0]
    for name in ("chain_id", "scene", "target", "replica", "budget", "done", "stop_reason"):
        assert getattr(got, name) == getattr(rec, name)
    assert_same(rec.state, got.state)
    assert_same(rec.best, got.best)
    assert_same(rec.detail, got.detail)
    assert_same(rec.accepted, got.accepted)
    for name, col in expected.evaluations.arrays().items():
        assert_same(col, back.evaluations.arrays()[name])
    assert_same(rec.history, got.history)
    assert got.steps == 2 and len(back.evaluations) == 5
    assert digest(back) == digest(expected)


def more_rows(state, steps=(2, 3), n_eval=4):
    """Append to a written ``state`` what a later checkpoint adds: history rows with a new
    column, an accepted design, evaluations; the chain state follows."""
    rec = state.chains[0]
    last = rec.last_history_row()
    for step in steps:
        row = {**last, "step": step, "status": "converged", "objective": 2.0 - 0.1 * step, "accepted": True,
               "current_objective": 2.0 - 0.1 * step, "terms.shape_a": 0.5, "n_converged": last["n_converged"] + 1}
        scheduler._append_row(rec.history, row)
        last = row
        rec.accepted.append({"step": step, "objective": row["objective"], "load": 90.0 + step,
                             "masks": np.full((3, 5), float(step)), "path": np.ones((5, 2)) * step})
    k = len(state.evaluations)
    for i in range(n_eval):
        state.evaluations.append(eval_id=k + i, chain=0, step=2 + i, status="converged", objective=1.0 + i,
                                 used=True, detail=False, worker=1, t_submit=0.0, t_start=0.0, t_end=0.0, message="")
    rec.state = {**rec.state, "step": 2 + len(steps), "history_start": 2,
                 "history": {"status": np.array(["converged"] * len(steps)), "step": np.array(steps)}}


def test_checkpoints_append_and_the_writer_keeps_only_new_rows(store):
    state = sample_state()
    whole = copy.deepcopy(state)
    store.write(state)
    # what was written is gone from the writer's memory; its counters say how much is stored
    rec = state.chains[0]
    assert rec.history == {} and rec.accepted == [] and len(state.evaluations.columns["eval_id"]) == 0
    assert (rec.steps, rec.accepted_stored, len(state.evaluations)) == (2, 1, 5)
    more_rows(state)
    state.evaluations.held = {state.evaluations.numbers[-1]}  # an outcome not consumed yet stays in memory
    state.meta["status"] = "complete"
    store.write(state)
    assert len(state.evaluations.columns["eval_id"]) == 1 and len(state.evaluations) == 9
    back = store.read()
    got = back.chains[0]
    assert back.meta["status"] == "complete" and back.meta["n_evaluations"] == 8
    assert got.history["step"] == [0, 1, 2, 3] and got.steps == 4
    assert got.history["terms.shape_a"][:2] == [math.nan] * 2 or np.isnan(got.history["terms.shape_a"][:2]).all()
    assert got.history["terms.shape_a"][2:] == [0.5, 0.5] and got.history["n_converged"] == [1, 1, 2, 3]
    assert [a["step"] for a in got.accepted] == [0, 2, 3] and got.accepted[2]["load"] == 93.0
    assert back.evaluations.columns["eval_id"] == list(range(8))
    # the full read puts every step back into the chain state; the head alone keeps the recent ones
    np.testing.assert_array_equal(got.state["history"]["step"], [0, 1, 2, 3])
    assert "history_start" not in got.state
    assert list(got.state["history"]["status"]) == got.history["status"]
    head = store.read(resume=True)
    assert head.chains[0].history == {} and head.chains[0].steps == 4 and len(head.evaluations) == 8
    assert head.chains[0].state["history_start"] == 2 and head.chains[0].last_history_row()["n_converged"] == 3
    assert head.chains[0].last_accepted_step == 3
    whole.chains[0].state = got.state
    assert digest(back) != digest(whole)  # the second checkpoint's rows are in it


def test_a_head_that_was_never_published_leaves_the_last_checkpoint(tmp_path, monkeypatch):
    s = HDF5Store(tmp_path / "c.h5")
    state = sample_state(3)
    s.write(state)
    more_rows(state)
    size = os.path.getsize(s.journal_path)

    def crash(*args):
        raise KeyboardInterrupt  # the process dies after appending the batch, before the rename

    monkeypatch.setattr(store_mod.os, "replace", crash)
    with pytest.raises(KeyboardInterrupt):
        s.write(state)
    monkeypatch.undo()
    assert os.path.getsize(s.journal_path) > size  # the batch is there ...
    with open(s.journal_path, "ab") as fh:
        fh.write(b"CCMBATCH\x07")  # ... and half of another frame
    back = HDF5Store(s.path).read()  # ... but not counted by the head
    assert len(back.evaluations) == 3 and back.chains[0].steps == 2
    assert any(n.startswith("c.h5.tmp-") for n in os.listdir(tmp_path))
    s.remove_stale_temporaries()
    assert sorted(os.listdir(tmp_path)) == ["c.h5", "c.h5.journal"]
    # a resumed writer cuts the uncommitted bytes off and appends after the committed ones
    again = HDF5Store(s.path)
    state = again.read(resume=True)
    more_rows(state, steps=(2,), n_eval=2)
    again.write(state)
    back = again.read()
    assert back.chains[0].history["step"] == [0, 1, 2] and back.evaluations.columns["eval_id"] == [0, 1, 2, 3, 4]


WRITER = """
import sys, time; sys.path.insert(0, {tests!r})
from test_store import sample_state, more_rows
from campaign.service.store import HDF5Store
s = HDF5Store({path!r})
if s.exists():
    state = s.read(resume=True)
else:
    state = sample_state(1)
    s.write(state)
print("writing", flush=True)
for i in range({batches}):
    step = state.chains[0].steps
    more_rows(state, steps=(step,), n_eval=200)
    s.write(state)
    time.sleep({pause})
print("ok")
"""


def check_consistent(state):
    """A store read at any moment: rows and counters agree, no row missing or doubled."""
    rec = state.chains[0]
    assert state.evaluations.columns["eval_id"] == list(range(len(state.evaluations)))
    assert len(state.evaluations) == state.meta["n_evaluations"] == 1 + 200 * (rec.steps - 2)
    assert rec.history["step"] == list(range(rec.steps)) and len(rec.accepted) == rec.steps - 1
    assert len(rec.state["history"]["step"]) == rec.steps


def test_readers_never_disturb_the_writer(tmp_path):
    """A separate process appends 30 checkpoints while this one reads the store in a loop."""
    path = tmp_path / "live.h5"
    writer = WRITER.format(tests=os.path.dirname(__file__), path=str(path), batches=30, pause=0.0)
    proc = subprocess.Popen([sys.executable, "-c", writer], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "HDF5_USE_FILE_LOCKING": "TRUE"})
    sizes = set()
    while proc.poll() is None:
        if not path.exists():
            continue
        with h5py.File(path, "r") as f:  # a plain reader of the head, default HDF5 locking on
            f.attrs["journal_bytes"]
        state = HDF5Store(path).read()
        check_consistent(state)
        sizes.add(len(state.evaluations))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0 and out.split() == ["writing", "ok"], err
    assert len(sizes) > 3  # it did read while the writer wrote
    check_consistent(HDF5Store(path).read())


def test_kill_9_of_the_writer_at_random_moments_leaves_a_store_that_resumes(tmp_path):
    path = tmp_path / "k.h5"
    rng = random.Random(5)
    steps_seen = []
    for _ in range(5):
        writer = WRITER.format(tests=os.path.dirname(__file__), path=str(path), batches=10**6, pause=0.0)
        proc = subprocess.Popen([sys.executable, "-c", writer], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        assert proc.stdout.readline().strip() == "writing", proc.stderr.read()
        time.sleep(rng.uniform(0.0, 0.3))
        proc.kill()
        proc.wait()
        state = HDF5Store(path).read()
        check_consistent(state)
        steps_seen.append(state.chains[0].steps)
    assert steps_seen == sorted(steps_seen) and steps_seen[-1] > steps_seen[0]  # each run appended more


def write_v1(path, old):
    """``old`` (a :class:`CampaignState` with its rows in memory) as a store of schema version 1."""
    with h5py.File(path, "w") as f:
        store_head.write_identity(f, old.meta, old.inputs)
        f.attrs["schema_version"] = 1
        store_codec.write_columns(f.create_group("evaluations"), old.evaluations.arrays())
        for rec in old.chains:
            g = f.create_group(f"chains/{rec.chain_id:05d}")
            for key in ("chain_id", "scene", "target", "replica", "budget", "done", "stop_reason"):
                g.attrs[key] = getattr(rec, key)
            store_codec.write_columns(g.create_group("history"), {k: store_codec.column_array(v, store_codec.column_kind(v))
                                                                  for k, v in rec.history.items()})
            store_codec.write_columns(g.create_group("accepted"), store_codec.ragged_columns(rec.accepted))
            for name in ("best", "detail", "state"):
                if getattr(rec, name) is not None:
                    store_codec.write_tree(g.create_group(name), getattr(rec, name))


def test_a_store_of_schema_version_1_is_read_and_resumed(tmp_path):
    """The single-snapshot layout of version 1: read whole; a resumed writer journals all of it."""
    old = sample_state()
    expected = copy.deepcopy(old)
    path = tmp_path / "v1.h5"
    write_v1(path, old)
    s = HDF5Store(path)
    assert digest(s.read()) == digest(expected)
    state = s.read(resume=True)
    s.write(state)
    back = HDF5Store(path).read()
    assert digest(back) == digest(expected) and h5py.File(path).attrs["schema_version"] == 2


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



def test_a_run_whose_lock_was_taken_over_writes_nothing_and_leaves_the_lock(tmp_path):
    """The fence: another run (another token) took the lock over; the store refuses this run's
    next write before touching head or journal, and this run's release leaves the other's lock."""
    from campaign.service.store import LockLost

    s = HDF5Store(tmp_path / "c.h5")
    lock = RunLock(s.path)
    lock.acquire()
    s.fence = lock.check
    state = sample_state(3)
    s.write(state)
    lock.check()  # still ours
    other = {"host": "node-b", "pid": 4242, "started": 0.0, "token": "f" * 32}
    with open(lock.path, "w") as fh:
        json.dump(other, fh)
    before = {p: open(p, "rb").read() for p in (s.path, s.journal_path)}
    more_rows(state)
    with pytest.raises(LockLost, match="pid 4242 on host node-b"):
        s.write(state)
    assert {p: open(p, "rb").read() for p in before} == before
    lock.release()
    assert json.load(open(lock.path)) == other

def test_eval_log_arrays_have_the_documented_dtypes():
    arrays = sample_state().evaluations.arrays()
    assert set(arrays) == set(store_mod.EVAL_COLUMNS)
    assert arrays["objective"].dtype == np.float64 and arrays["used"].dtype == bool
    assert len(EvalLog()) == 0


@pytest.mark.parametrize("damage", ["length", "magic", "payload"])
def test_a_damaged_journal_batch_is_refused_without_reading_past_the_committed_end(tmp_path, damage):
    """A batch frame whose length field says 2^60 bytes (or whose magic or checksum is wrong)
    is refused with a StoreError naming the batch; nothing reads or allocates that length."""
    s = HDF5Store(tmp_path / "c.h5")
    state = sample_state(3)
    s.write(state)
    more_rows(state)
    s.write(state)
    with open(s.journal_path, "r+b") as fh:
        fh.seek(journal.JOURNAL_HEADER)
        magic, n, crc = journal.FRAME.unpack(fh.read(journal.FRAME.size))
        fh.seek(journal.JOURNAL_HEADER)
        if damage == "length":
            fh.write(journal.FRAME.pack(magic, 1 << 60, crc))
        elif damage == "magic":
            fh.write(b"XXXXXXXX")
        else:
            fh.seek(journal.JOURNAL_HEADER + journal.FRAME.size + n // 2)
            fh.write(b"\xff\x00\xff")
    with pytest.raises(StoreError, match="batch 0 at byte"):
        HDF5Store(s.path).read()
