"""The run lock as a lease: renewed at every checkpoint, taken over only when lapsed and atomically,
waited for by resubmitted jobs; two writers started at once: exactly one runs."""

import builtins
import json
import os
import socket
import subprocess
import sys
import threading
import time

import pytest

from campaign.service.store import HDF5Store, LockLost, RunLock, StoreError
from helpers import CAMPAIGN, ROOT
from test_store import more_rows, sample_state

OTHER = {"host": "node-b", "pid": 4242, "started": 0.0, "token": "b" * 32}


def write_lock(store_path, expires_in, **fields):
    """A lock of another host whose lease ends ``expires_in`` s from now."""
    content = {**OTHER, "expires": time.time() + expires_in, "lease_s": 300.0, **fields}
    with open(str(store_path) + ".lock", "w") as fh:
        json.dump(content, fh)
    return content


def said():
    lines = []
    return lines, lines.append


def test_an_expired_lease_of_another_host_is_taken_over_and_said(tmp_path):
    """Before: a lock of another host was taken over only with --force-unlock."""
    write_lock(tmp_path / "c.h5", expires_in=-5.0)
    lines, say = said()
    lock = RunLock(tmp_path / "c.h5", say=say)
    lock.acquire()
    assert lock.owner()["token"] == lock.token and lock.taken_from is None
    assert len(lines) == 1 and "took over the run lock of pid 4242 on host node-b: its lease expired 5 s ago" in lines[0]
    lock.release()
    assert not os.path.exists(lock.path)


def test_a_live_lease_is_refused_or_waited_for(tmp_path):
    write_lock(tmp_path / "c.h5", expires_in=30.0)
    with pytest.raises(StoreError, match="pid 4242 on host node-b.*its lease expires in (29|30) s"):
        RunLock(tmp_path / "c.h5").acquire()
    write_lock(tmp_path / "c.h5", expires_in=1.0)
    lines, say = said()
    lock = RunLock(tmp_path / "c.h5", wait_s=20.0, say=say)
    t0 = time.monotonic()
    lock.acquire()
    assert 0.8 < time.monotonic() - t0 < 10.0  # it waited for the expiry, not for wait_s
    assert "waiting up to 20 s for the run lock of pid 4242 on host node-b" in lines[0]
    assert "took over" in lines[1] and lock.owner()["token"] == lock.token
    lock.release()


def test_the_lease_is_renewed_at_every_checkpoint(tmp_path):
    s = HDF5Store(tmp_path / "c.h5")
    lock = RunLock(s.path, lease_s=300.0)
    lock.acquire()
    s.fence = lock.check
    first = lock.owner()
    assert 299.0 < first["expires"] - time.time() <= 300.0 and first["lease_s"] == 300.0
    state = sample_state(3)
    expiries = []
    for _ in range(3):
        time.sleep(0.05)
        s.write(state)
        more_rows(state, steps=(state.chains[0].steps,))
        expiries.append(lock.owner()["expires"])
    assert first["expires"] < expiries[0] < expiries[1] < expiries[2]
    lock.release()


def test_a_lapsed_owner_continues_unless_another_run_took_over(tmp_path):
    """An owner that missed its renewals: nobody took over, so it renews (by a swap) and goes
    on; once another run took over, its next check stops it and its release leaves the other's lock."""
    path = tmp_path / "c.h5"
    first = RunLock(path, lease_s=0.2)
    first.acquire()
    time.sleep(0.3)
    first.check()
    assert first.owner()["token"] == first.token and first.owner()["lease_s"] >= 4 * 0.3  # it noticed the long gap
    first.check()
    assert first.owner()["lease_s"] >= 4 * 0.3  # and keeps it: the longest gap so far, not the last one
    time.sleep(first.owner()["lease_s"] + 0.1)
    second = RunLock(path, say=lambda text: None)
    second.acquire()
    with pytest.raises(LockLost, match="held by pid"):
        first.check()
    first.release()
    assert second.owner()["token"] == second.token
    second.release()


@pytest.fixture
def both_read_first(monkeypatch, tmp_path):
    """Each racing thread's first opening of the lock file for reading waits for the other's:
    both judge the same lock before either acts (the worst interleaving of two takeovers)."""
    barrier = threading.Barrier(2, timeout=3)
    seen = set()
    real_open = builtins.open
    lock_path = str(tmp_path / "c.h5.lock")

    def opening(file, mode="r", *args, **kwargs):
        fh = real_open(file, mode, *args, **kwargs)
        me = threading.get_ident()
        racer = threading.current_thread().name.startswith("racer")
        if racer and str(file) == lock_path and "r" in mode and "+" not in mode and me not in seen:
            seen.add(me)
            try:
                barrier.wait()
            except threading.BrokenBarrierError:
                pass
        return fh

    monkeypatch.setattr(builtins, "open", opening)


@pytest.mark.parametrize("stale", ["dead process", "expired lease", "force"])
def test_two_takeovers_of_one_lapsed_lock_cannot_both_win(tmp_path, both_read_first, stale):
    """Before: each removed the lock it judged stale and created its own, so the second
    could remove the first's new lock and both held it."""
    if stale == "dead process":
        gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
        write_lock(tmp_path / "c.h5", expires_in=300.0, host=socket.gethostname(), pid=int(gone.stdout))
    else:
        write_lock(tmp_path / "c.h5", expires_in=-1.0 if stale == "expired lease" else 300.0)
    locks = [RunLock(tmp_path / "c.h5", force=stale == "force") for _ in range(2)]
    outcomes = [None, None]

    def take(i):
        try:
            locks[i].acquire()
            outcomes[i] = "won"
        except StoreError:
            outcomes[i] = "refused"

    threads = [threading.Thread(target=take, args=(i,), name=f"racer-{i}") for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert sorted(outcomes) == ["refused", "won"]
    winner = locks[outcomes.index("won")]
    assert json.load(open(winner.path))["token"] == winner.token
    winner.check()


RACER = """
import os, sys, time
from campaign.service.run_lock import RunLock
from campaign.service.store import StoreError
lock = RunLock(sys.argv[1])
time.sleep(max(0.0, float(sys.argv[2]) - time.time()))
try:
    lock.acquire()
except StoreError:
    print("refused", flush=True)
else:
    print("won", flush=True)
    end = time.monotonic() + 30
    while not os.path.exists(sys.argv[3]) and time.monotonic() < end:  # hold it until every racer answered
        time.sleep(0.02)
    lock.check()
    lock.release()
"""


def test_processes_racing_for_an_expired_lease_exactly_one_wins(tmp_path):
    store = str(tmp_path / "c.h5")
    for round_ in range(2):
        write_lock(store, expires_in=-1.0)
        start, done = time.time() + 1.0, str(tmp_path / f"done-{round_}")  # start: after every racer's imports
        procs = [subprocess.Popen([sys.executable, "-c", RACER, store, str(start), done], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, cwd=ROOT) for _ in range(4)]
        answers = sorted(p.stdout.readline().strip() for p in procs)
        open(done, "w").close()
        results = [p.communicate(timeout=60) for p in procs]
        assert answers == ["refused"] * 3 + ["won"], results
        assert all(p.returncode == 0 for p in procs), results
        assert not os.path.exists(store + ".lock")


@pytest.mark.parametrize("before", ["no lock", "a lapsed lock"])
def test_two_campaigns_started_at_once_one_runs_the_other_exits_2(tmp_path, capsys, before):
    """On a new store, or on one whose lock lapsed with a job killed with its node (two
    requeued jobs): exactly one runs to the end, the other is refused in one line."""
    from test_campaign_cli import digest_of, reference_store, write_config

    cfg, out = write_config(tmp_path, steps=30, cost=0.002, replicas=1)
    reference = reference_store(cfg)
    if before == "a lapsed lock":
        write_lock(out, expires_in=-10.0)
    runs = [subprocess.Popen([*CAMPAIGN, cfg, "--serial"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for _ in range(2)]
    results = [(p.wait(120), *p.communicate()) for p in runs]
    codes = sorted(code for code, _, _ in results)
    assert codes == [0, 2], results
    loser = next(err for code, _, err in results if code == 2)
    assert "holds the run lock of this store" in loser and loser.count("\n") == 1
    assert digest_of(out, capsys) == digest_of(reference, capsys)
    assert not os.path.exists(out + ".lock")


def test_a_resubmitted_run_waits_for_the_lapsing_lease_with_lock_wait(tmp_path, capsys):
    from campaign.cli import run as cli_run
    from test_campaign_cli import write_config

    cfg, out = write_config(tmp_path, steps=4, cost=0.0, replicas=1)
    write_lock(out, expires_in=1.0)
    assert cli_run.main([cfg, "--serial"]) == 2
    assert "its lease expires in" in capsys.readouterr().err
    assert cli_run.main([cfg, "--serial", "--lock-wait", "30"]) == 0
    err = capsys.readouterr().err
    assert "waiting up to 30 s for the run lock of pid 4242 on host node-b" in err
    assert "took over the run lock of pid 4242 on host node-b: its lease expired" in err
    assert cli_run.main([cfg, "--serial", "--lock-wait", "-1"]) == 2
    assert "--lock-wait: must be" in capsys.readouterr().err


@pytest.mark.parametrize("script", ["slurm.sh", "pbs.sh"])
def test_job_templates_resubmit_without_force_unlock(script):
    """A requeued job must not take over a lease its original may still renew (a late original on
    another node): the templates wait for the lease (--lock-wait) instead of forcing the lock."""
    commands = [line for line in open(os.path.join(ROOT, "jobs", script)) if "ccm-campaign \"$CONFIG\"" in line
                and not line.lstrip().startswith("#")]
    assert commands and all("--force-unlock" not in c and "--lock-wait" in c for c in commands)


def test_what_killed_runs_left_beside_the_lock_is_tidied_but_not_a_live_claim(tmp_path):
    store = tmp_path / "c.h5"
    stale_tmp = tmp_path / "c.h5.lock.new-0123"
    stale_tmp.write_bytes(b"{}")
    os.utime(stale_tmp, (time.time() - 3600, time.time() - 3600))
    fresh_tmp = tmp_path / "c.h5.lock.new-4567"  # a run writing its lock right now
    fresh_tmp.write_bytes(b"{}")
    dead_claim = tmp_path / "c.h5.lock.claim-00000000000000aa"
    dead_claim.write_text(json.dumps({**OTHER, "expires": time.time() - 1.0}))
    live_claim = tmp_path / "c.h5.lock.claim-00000000000000bb"
    live_claim.write_text(json.dumps({**OTHER, "expires": time.time() + 60.0}))
    lock = RunLock(store)
    lock.acquire()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["c.h5.lock", fresh_tmp.name, live_claim.name])
    lock.release()


def test_a_lock_whose_directory_became_a_file_is_lost_not_a_crash(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    lock = RunLock(out / "c.h5")
    lock.acquire()
    os.remove(lock.path)
    out.rmdir()
    out.write_text("not a directory")
    with pytest.raises(LockLost, match="nobody"):
        lock.check()
