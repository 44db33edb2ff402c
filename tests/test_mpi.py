"""The MPI master/worker path; every mpirun runs under a timeout.

``mpirun`` and ``ccm-campaign`` are looked up next to the running interpreter (the
venv's ``bin/``, then the base interpreter's, where a venv with system site packages
finds mpich), then on PATH, so the tests run from a plain ``python -m pytest`` without
an activated venv. They are skipped only when mpi4py is not installed; with mpi4py
installed, a missing or broken MPI fails every test here, loudly.
"""

import importlib.util
import os
import shutil
import signal
import subprocess
import sys

import pytest

from campaign.cli import report as cli_report

from campaign.cli import run as cli_run
from campaign.service.store import HDF5Store
from helpers import CAMPAIGN, ROOT, steps_in, wait_for
from test_campaign_cli import breaker_config, digest_of, reference_store, write_config

pytestmark = pytest.mark.mpi

TIMEOUT = 120

if importlib.util.find_spec("mpi4py") is None:  # pragma: no cover
    pytest.skip("mpi4py is not installed", allow_module_level=True)


def interpreter_bins():
    """``bin/`` folders of the running interpreter: its own (a venv's), then the base one's."""
    folders = [os.path.dirname(sys.executable), os.path.join(sys.prefix, "bin"),
               os.path.join(sys.base_prefix, "bin"), os.path.dirname(os.path.realpath(sys.executable))]
    return list(dict.fromkeys(folders))


def find_program(name):
    """Absolute path of ``name`` next to the interpreter, else on PATH, else None."""
    for folder in interpreter_bins():
        candidate = os.path.join(folder, name)
        if os.path.isfile(candidate) and os.access(candidate, os.X_OK):
            return candidate
    return shutil.which(name)


MPIRUN = find_program("mpirun")


@pytest.fixture(scope="module", autouse=True)
def working_mpi():
    """mpi4py is installed, so MPI must work: no mpirun, or one that cannot start mpi4py, fails."""
    assert MPIRUN is not None, (
        f"mpi4py is installed but mpirun is not in {', '.join(interpreter_bins())} nor on PATH"
    )
    # Only rank 0 prints: two ranks writing to one pipe can interleave their characters.
    probe = ("from mpi4py import MPI; c = MPI.COMM_WORLD; n = c.allreduce(1); g = c.gather(c.Get_rank()); "
             "c.Get_rank() or print(n, *g)")
    run = subprocess.run([MPIRUN, "-n", "2", sys.executable, "-c", probe], capture_output=True, text=True,
                         timeout=TIMEOUT)
    assert run.returncode == 0, f"{MPIRUN} -n 2 cannot run mpi4py: {run.stderr.strip()}"
    assert run.stdout.split() == ["2", "0", "1"], run.stdout


def test_mpirun_starts_two_ranks_of_mpi4py(working_mpi):
    """The fixture's check as a test of its own, so a broken MPI shows up by name."""


def mpirun(n, *args, timeout=TIMEOUT, **kw):
    return subprocess.run([MPIRUN, "-n", str(n), *CAMPAIGN, *args], capture_output=True, text=True,
                          timeout=timeout, **kw)


def popen(n, *args):
    return subprocess.Popen([MPIRUN, "-n", str(n), *CAMPAIGN, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def master_pid(store):
    """The master's pid, from the run lock it holds."""
    import json

    with open(store + ".lock") as fh:
        return json.load(fh)["pid"]


def test_serial_n2_and_n3_give_the_same_digest(tmp_path, capsys):
    # three chains: with -n 3 (2 workers) and -n 2 (master + 1 worker) no chain
    # waits, and with few chains per worker some steps are speculative
    cfg, out = write_config(tmp_path, steps=50, cost=0.003, replicas=1,
                            chains={"scenes": [os.path.join(ROOT, "configs", "scenes", "small.yaml")],
                                    "targets": [os.path.join(ROOT, "configs", "targets", t) for t in
                                                ("kink1_mid_45.yaml", "kink2_jog.yaml", "kink2_hook.yaml")],
                                    "replicas": 1})
    assert cli_run.main([cfg, "--serial"]) == 0
    digests = {"serial": digest_of(out, capsys)}
    for n in (2, 3):
        store = str(tmp_path / f"n{n}.h5")
        run = mpirun(n, cfg, "--output", store)
        assert run.returncode == 0, run.stderr
        digests[f"-n {n}"] = digest_of(store, capsys)
        last = HDF5Store(store).read().meta["runs"][-1]
        assert last["transport"] == "mpi" and last["mpi_size"] == n
        assert last["master_evaluates"] is (n == 2)
    store = str(tmp_path / "futures.h5")  # the same ranks behind mpi4py.futures.MPICommExecutor
    run = mpirun(3, cfg, "--output", store, "--executor", "futures")
    assert run.returncode == 0, run.stderr
    digests["-n 3 futures"] = digest_of(store, capsys)
    last = HDF5Store(store).read(resume=True).meta["runs"][-1]
    assert (last["transport"], last["executor"], last["mpi_size"]) == ("mpi", "MPICommExecutor", 3)
    assert len(set(digests.values())) == 1, digests


def test_circuit_breaker_verdict_is_the_same_for_any_rank_count(tmp_path, capsys):
    cfg, out = breaker_config(tmp_path)
    assert cli_run.main([cfg, "--serial"]) == 4
    digests = {"serial": digest_of(out, capsys)}
    for n in (2, 3):
        store = str(tmp_path / f"n{n}.h5")
        run = mpirun(n, cfg, "--output", store)
        assert run.returncode == 4, run.stderr
        digests[f"-n {n}"] = digest_of(store, capsys)
    assert len(set(digests.values())) == 1, digests


def test_kill_9_of_the_master_then_resume(tmp_path, capsys):
    cfg, out = write_config(tmp_path, steps=100, cost=0.03, replicas=1)
    reference = reference_store(cfg)
    proc = popen(2, cfg)
    try:
        assert wait_for(lambda: steps_in(out) >= 8)
        os.kill(master_pid(out), signal.SIGKILL)
        proc.communicate(timeout=TIMEOUT)  # mpirun tears the job down: no orphaned worker keeps it alive
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0
    assert HDF5Store(out).read().status == "running"
    run = mpirun(3, cfg, "--resume")  # another rank count, for good measure
    assert run.returncode == 0, run.stderr
    assert digest_of(out, capsys) == digest_of(reference, capsys)


def rank_pid(rank, marker):
    """Pid of the ccm-campaign process of MPI rank ``rank`` whose command line holds ``marker``."""
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/environ", "rb") as fh:
                env = fh.read().split(b"\0")
            with open(f"/proc/{pid}/cmdline", "rb") as fh:
                cmd = fh.read()
        except OSError:
            continue
        if f"PMI_RANK={rank}".encode() in env and marker.encode() in cmd and b"ccm-campaign" in cmd:
            return int(pid)
    return None


@pytest.mark.parametrize("executor, level", [("builtin", None), ("futures", None),
                                             pytest.param("builtin", "serialized", marks=pytest.mark.slow)])
def test_a_silent_worker_rank_ends_the_run_with_a_checkpoint_and_exit_5(tmp_path, capsys, executor, level):
    """A frozen rank (SIGSTOP: no results, no heartbeats), as a dead rank looks under a launcher
    that does not tear the job down: the master checkpoints and ends the job instead of waiting.
    Also at ``MPI_THREAD_SERIALIZED``, where the builtin workers beat through a lock. The
    candidate the rank held has a strike that a clock decided, remembered as such; its
    attempt on resume converges, so the store stays reproducible."""
    # 2 chains x 300 steps: the live worker alone needs far longer than the heartbeat
    # timeout, so the run cannot end before the master notices the frozen rank.
    cfg, out = write_config(tmp_path, steps=300, cost=0.02, replicas=1, parallel={"heartbeat_timeout_s": 3.0})
    reference = reference_store(cfg)
    env = {**os.environ, **({"MPI4PY_RC_THREAD_LEVEL": level} if level else {})}
    proc = subprocess.Popen([MPIRUN, "-n", "3", *CAMPAIGN, cfg, "--executor", executor], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert wait_for(lambda: steps_in(out) >= 5)
        os.kill(rank_pid(2, cfg), signal.SIGSTOP)
        _, err = proc.communicate(timeout=TIMEOUT)  # waiting for the frozen rank would raise TimeoutExpired
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == cli_run.EXIT_WORKER_LOST == 5, err
    assert "worker rank 2 is dead: nothing heard for parallel.heartbeat_timeout_s = 3 s" in err
    state = HDF5Store(out).read()
    assert state.status == "worker_lost" and 5 <= steps_in(out) < 600
    # The task the rank was evaluating (none if it stopped between two) has a strike that the
    # heartbeat's clock decided, remembered as such unless its step was consumed otherwise
    # (a superseded speculative candidate); the futures engine does not know which task a rank ran.
    crashed = list(state.evaluations.columns["status"]).count("crashed")
    assert crashed <= (executor == "builtin")
    assert set(state.meta["clock_strikes"].values()) <= {"crashed (parallel.heartbeat_timeout_s)"}
    assert len(state.meta["clock_strikes"]) <= crashed and state.meta["reproducible"] is True
    run = mpirun(2, cfg, "--resume")
    assert run.returncode == 0, run.stderr
    assert digest_of(out, capsys) == digest_of(reference, capsys)
    assert HDF5Store(out).read().meta["reproducible"] is True


def test_sigterm_to_mpirun_exits_resumable(tmp_path):
    cfg, out = write_config(tmp_path, steps=60, cost=0.02, replicas=1)
    proc = popen(3, cfg)
    assert wait_for(lambda: steps_in(out) >= 5)
    proc.send_signal(signal.SIGTERM)  # what SLURM sends before the wall-time kill
    _, err = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 3, err
    assert HDF5Store(out).read().status == "interrupted"
    assert f"Resume with:  mpirun -n 3 ccm-campaign {cfg} --resume" in err


def test_master_failure_aborts_instead_of_hanging(tmp_path):
    """The store's directory turns into a file mid-run: the next checkpoint fails on the master."""
    outdir = tmp_path / "out"
    cfg, out = write_config(tmp_path, steps=200, cost=0.02, replicas=1, output=str(outdir / "s.h5"))
    proc = popen(2, cfg)
    assert wait_for(lambda: steps_in(out) >= 3)
    shutil.rmtree(outdir)
    outdir.write_text("not a directory")
    _, err = proc.communicate(timeout=TIMEOUT)  # a hang raises TimeoutExpired
    # The lock file went with the directory: the fence stops the master before it writes
    # (exit 6, said in one line); without the fence the write itself fails (a traceback).
    assert proc.returncode not in (0, 3)
    assert "no longer holds the run lock" in err or "Traceback" in err


def test_the_dask_backend_under_mpi_is_refused_in_one_line_with_exit_2(tmp_path):
    cfg, out = write_config(tmp_path, parallel={"backend": "dask"})
    run = mpirun(2, cfg)
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(lines) == 1 and "parallel.backend: dask runs without MPI" in lines[0], lines
    assert not os.path.exists(out + ".lock")


def test_bad_config_under_mpi_exits_2_on_every_rank(tmp_path):
    cfg, _ = write_config(tmp_path, seed=-1)
    run = mpirun(3, cfg)
    assert run.returncode == 2 and run.stderr.count("seed: must be >= 0") == 1


def test_main_job_command_at_reduced_budget(tmp_path):
    """The README's main job, `mpirun -n 2 ccm-campaign configs/sweep.yaml`, with 2 steps per chain."""
    store = str(tmp_path / "sweep.h5")
    run = mpirun(2, os.path.join(ROOT, "configs", "sweep.yaml"), "--steps", "2", "--output", store,
                 "--progress", "log")
    assert run.returncode == 0, run.stderr
    assert f"ccm-campaign report {store}" in run.stdout
    state = HDF5Store(store).read()
    assert [c.steps for c in state.chains] == [2] * 6
    assert cli_report.main([store]) == 0


@pytest.mark.slow  # about 3-4 min here: three runs of the real solver
def test_real_solver_gives_the_same_digest_serial_n2_and_n3(tmp_path, capsys):
    """The README's campaign (configs/sweep.yaml) with the real solver, a few steps per chain."""
    config = os.path.join(ROOT, "configs", "sweep.yaml")
    serial = str(tmp_path / "serial.h5")
    assert cli_run.main([config, "--serial", "--steps", "3", "--output", serial, "--progress", "quiet"]) == 0
    digests = {"serial": digest_of(serial, capsys)}
    for n in (2, 3):
        store = str(tmp_path / f"n{n}.h5")
        run = mpirun(n, config, "--steps", "3", "--output", store, "--progress", "quiet", timeout=600)
        assert run.returncode == 0, run.stderr
        digests[f"-n {n}"] = digest_of(store, capsys)
    assert HDF5Store(serial).read().meta["reproducible"] is True
    assert len(set(digests.values())) == 1, digests


@pytest.mark.parametrize("level", ["serialized", "funneled"])
def test_without_thread_multiple_a_busy_rank_is_not_declared_dead(tmp_path, capsys, level):
    """Below MPI_THREAD_MULTIPLE: at ``serialized`` the builtin workers beat through a lock,
    at ``funneled`` they cannot beat at all. Either way a rank evaluating for longer than
    parallel.heartbeat_timeout_s is busy, not dead: the run finishes (exit 0) with the serial
    digest, reproducible; hung ranks are still caught by kill_after_s."""
    cfg, out = write_config(tmp_path, steps=2, cost=2.5, replicas=1, parallel={"heartbeat_timeout_s": 1.0})
    reference = reference_store(cfg)
    run = mpirun(2, cfg, env={**os.environ, "MPI4PY_RC_THREAD_LEVEL": level})
    assert run.returncode == 0, run.stderr
    assert "is dead" not in run.stderr
    assert digest_of(out, capsys) == digest_of(reference, capsys)
    assert HDF5Store(out).read().meta["reproducible"] is True
