"""`ccm-campaign run / report / validate` end to end, serial and with a local process pool.

Subprocess tests (kill -9, SIGTERM, imports) run the console script under a
timeout; everything else calls ``main(argv)`` in-process.
"""

import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

from campaign.cli import report as cli_report

from campaign.cli import run as cli_run
from campaign.service.store import HDF5Store
from helpers import CAMPAIGN, config_path, steps_in, wait_for

TIMEOUT = 120


def write_config(tmp_path, name="c", steps=40, cost=0.002, replicas=2, **sections):
    data = {
        "version": 1,
        "name": name,
        "seed": 5,
        "evaluator": "synthetic",
        "chains": {
            "scenes": [config_path("scenes", "small.yaml")],
            "targets": [config_path("targets", "kink1_mid_45.yaml"), config_path("targets", "kink2_jog.yaml")],
            "replicas": replicas,
        },
        "stopping": {"steps": steps},
        "synthetic": {"cost_s": cost, "jitter": 0.5, "work": "sleep"},  # exact wall time, no CPU taken on a loaded machine
        "store": {"checkpoint_interval_s": 0.2},
        "progress": {"mode": "quiet"},
        "output": str(tmp_path / f"{name}.h5"),
    }
    data.update(sections)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path), data["output"]


def digest_of(store, capsys):
    capsys.readouterr()
    assert cli_report.main([store, "--digest"]) == 0
    value = capsys.readouterr().out.strip()
    assert len(value) == 64
    return value


def reference_store(cfg):
    """A serial run of ``cfg`` with instant evaluations, for its digest: how long a synthetic
    evaluation takes is not part of the physics, so the digest is that of ``cfg``."""
    with open(cfg) as fh:
        data = yaml.safe_load(fh)
    data["synthetic"] = {**data.get("synthetic", {}), "cost_s": 0.0}
    data["output"] = data["output"][: -len(".h5")] + "-ref.h5"
    path = cfg[: -len(".yaml")] + "-ref.yaml"
    with open(path, "w") as fh:
        yaml.safe_dump(data, fh)
    assert cli_run.main([path, "--serial"]) == 0
    return data["output"]


def ccm(*args, **kw):
    return subprocess.run([*CAMPAIGN, *args], capture_output=True, text=True, timeout=TIMEOUT, **kw)


def test_serial_and_process_pool_give_the_same_store(tmp_path, capsys):
    cfg, out = write_config(tmp_path)
    assert cli_run.main([cfg, "--serial"]) == 0
    assert "Inspect it with:  ccm-campaign report" in capsys.readouterr().out
    pool = str(tmp_path / "pool.h5")
    assert cli_run.main([cfg, "--processes", "2", "--output", pool]) == 0
    assert digest_of(out, capsys) == digest_of(pool, capsys)
    assert HDF5Store(pool).read().meta["runs"][-1]["transport"] == "processes"
    futures = str(tmp_path / "futures.h5")  # the same pool behind the concurrent.futures contract
    assert cli_run.main([cfg, "--processes", "2", "--executor", "futures", "--output", futures]) == 0
    assert digest_of(out, capsys) == digest_of(futures, capsys)
    assert HDF5Store(futures).read(resume=True).meta["runs"][-1]["executor"] == "ProcessPoolExecutor"
    assert cli_run.main([cfg, "--serial", "--executor", "futures", "--output", futures]) == 2


def test_existing_store_is_never_overwritten_without_asking(tmp_path, capsys):
    cfg, out = write_config(tmp_path, steps=5)
    assert cli_run.main([cfg]) == 0
    before = os.stat(out).st_mtime_ns
    assert cli_run.main([cfg]) == 2
    err = capsys.readouterr().err
    assert "already exists: add --resume" in err and err.count("\n") == 1
    assert os.stat(out).st_mtime_ns == before
    assert cli_run.main([cfg, "--resume"]) == 0
    assert "already complete" in capsys.readouterr().out and os.stat(out).st_mtime_ns == before
    assert cli_run.main([cfg, "--resume", "--overwrite"]) == 2
    assert cli_run.main([cfg, "--overwrite"]) == 0
    assert os.stat(out).st_mtime_ns != before


def test_resume_with_larger_budget_continues_and_matches_a_direct_run(tmp_path, capsys):
    cfg, out = write_config(tmp_path, steps=30)
    assert cli_run.main([cfg, "--steps", "12"]) == 0
    assert cli_run.main([cfg, "--resume"]) == 0  # the configured budget, 30
    direct = str(tmp_path / "direct.h5")
    assert cli_run.main([cfg, "--output", direct]) == 0
    assert digest_of(out, capsys) == digest_of(direct, capsys)
    assert [c.steps for c in HDF5Store(out).read().chains] == [30] * 4


def test_resume_refuses_a_physics_change_naming_the_fields(tmp_path, capsys):
    cfg, out = write_config(tmp_path, steps=5)
    assert cli_run.main([cfg]) == 0
    changed, _ = write_config(tmp_path, steps=9, seed=6, mutation={"probability": 0.3})
    capsys.readouterr()
    assert cli_run.main([changed, "--resume"]) == 2
    err = capsys.readouterr().err
    assert "mutation.probability, seed: changed since the store was started" in err


def test_report_summary_and_json(tmp_path, capsys):
    cfg, out = write_config(tmp_path, steps=6, synthetic={"fault": "raise", "fault_fraction": 0.3})
    assert cli_run.main([cfg]) == 0
    capsys.readouterr()
    assert cli_report.main([out]) == 0
    text = capsys.readouterr().out
    assert "c: complete" in text and "error" in text
    assert cli_report.main([out, "--json"]) == 0
    import json

    s = json.loads(capsys.readouterr().out)
    assert [c["steps"] for c in s["chains"]] == [6] * 4 and s["status_counts"]["error"] > 0
    assert cli_report.main([str(tmp_path / "none.h5")]) == 2


def test_kill_9_then_resume_gives_the_uninterrupted_digest(tmp_path, capsys):
    cfg, out = write_config(tmp_path, steps=100, cost=0.03, replicas=1)
    reference = reference_store(cfg)
    proc = subprocess.Popen([*CAMPAIGN, cfg, "--serial"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        assert wait_for(lambda: steps_in(out) >= 8)
        proc.kill()  # SIGKILL: no handler runs
        proc.wait(TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
    partial = steps_in(out)
    assert 8 <= partial < 200 and HDF5Store(out).read().status == "running"
    assert os.path.exists(out + ".lock")  # left behind; the next run takes it over
    first = ccm(cfg, "--resume")
    assert first.returncode == 0, first.stderr
    assert digest_of(out, capsys) == digest_of(reference, capsys)
    again = ccm(cfg, "--resume")
    assert again.returncode == 0 and "nothing to do" in again.stdout


@pytest.mark.slow  # 45-290 s here, depending on the machine's load (21 process start-ups)
def test_kill_9_at_20_random_moments_then_resume_gives_the_uninterrupted_digest(tmp_path, capsys):
    """Each run is killed at a random moment (during start-up, evaluation or a checkpoint
    write), the next resumes the store and is killed in turn; the last one completes."""
    import random

    cfg, out = write_config(tmp_path, steps=150, cost=0.01, replicas=1, store={"checkpoint_interval_s": 0.05})
    reference = reference_store(cfg)
    rng = random.Random(20)
    progress = []
    for moment in range(20):
        args = [*CAMPAIGN, cfg, "--serial"] + (["--resume"] if os.path.exists(out) else [])
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wait_for(lambda: steps_in(out) > (progress[-1] if progress else 0), timeout=20)  # started evaluating
        time.sleep(rng.uniform(0.0, 0.4))
        proc.kill()
        proc.wait(TIMEOUT)
        progress.append(steps_in(out))
    assert progress[-1] < 300, progress  # every kill interrupted the campaign
    final = ccm(cfg, "--serial", *(["--resume"] if os.path.exists(out) else []))
    assert final.returncode == 0, final.stderr
    assert digest_of(out, capsys) == digest_of(reference, capsys)


def test_sigterm_checkpoints_and_exits_resumable(tmp_path, capsys):
    cfg, out = write_config(tmp_path, steps=60, cost=0.02, replicas=1)
    proc = subprocess.Popen([*CAMPAIGN, cfg], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    assert wait_for(lambda: steps_in(out) >= 5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == cli_run.EXIT_INTERRUPTED == 3
    assert "stopped by SIGTERM; checkpoint written" in err and "--resume" in err
    assert HDF5Store(out).read().status == "interrupted"
    capsys.readouterr()
    cli_report.main([out])
    assert "not finished" in capsys.readouterr().out
    assert cli_run.main([cfg, "--resume"]) == 0
    assert HDF5Store(out).read().status == "complete"


@pytest.mark.parametrize("gap_s", [0.0, 0.003])
def test_a_second_sigint_stops_at_once_and_leaves_a_store_that_resumes_to_the_same_digest(tmp_path, capsys,
                                                                                           gap_s):
    cfg, out = write_config(tmp_path, steps=40, cost=0.01, replicas=1)
    reference = reference_store(cfg)
    proc = subprocess.Popen([*CAMPAIGN, cfg], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    assert wait_for(lambda: steps_in(out) >= 5)
    proc.send_signal(signal.SIGINT)
    time.sleep(gap_s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 3, err
    assert "Traceback" not in err and HDF5Store(out).read().status == "interrupted"
    assert cli_run.main([cfg, "--resume"]) == 0
    assert digest_of(out, capsys) == digest_of(reference, capsys)


def test_serial_and_single_rank_runs_never_import_mpi(tmp_path):
    cfg, out = write_config(tmp_path, steps=3)
    probe = (
        "import sys\n"
        "from campaign.cli import main\n"
        f"rc = main([{cfg!r}, '--overwrite'] + sys.argv[1:])\n"
        "assert rc == 0, rc\n"
        "print('mpi4py.MPI' in sys.modules)\n"
    )
    for extra, env in ((["--serial"], {}), ([], {"PMI_SIZE": "1", "PMI_RANK": "0"})):
        run = subprocess.run([sys.executable, "-c", probe, *extra], capture_output=True, text=True,
                             timeout=TIMEOUT, env={**os.environ, **env})
        assert run.returncode == 0, run.stderr
        assert run.stdout.strip().splitlines()[-1] == "False"


def test_bad_config_is_one_line_and_exit_2_from_the_console_script(tmp_path):
    cfg, _ = write_config(tmp_path, parallel={"speculate": 2})
    for args in ((cfg,), ("validate", cfg)):
        run = ccm(*args)
        assert run.returncode == 2
        assert run.stderr.count("\n") == 1 and "parallel.speculate: unknown key" in run.stderr
        assert "Traceback" not in run.stderr


def test_circuit_breaker_exit_code(tmp_path):
    cfg, out = write_config(tmp_path, steps=500, synthetic={"fault": "raise", "fault_fraction": 1.0})
    run = ccm(cfg)
    assert run.returncode == 4
    assert "circuit breaker: 4 of 4 chains stopped" in run.stderr and "last 50 consumed steps" in run.stderr
    state = HDF5Store(out).read()
    assert state.status == "circuit_breaker" and [c.steps for c in state.chains] == [50] * 4


def breaker_config(tmp_path, name="cb"):
    """Faults near the breaker's threshold: some chains trip, some do not."""
    return write_config(tmp_path, name=name, steps=40, cost=0.001, synthetic={"fault": "raise", "fault_fraction": 0.5},
                        circuit_breaker={"window": 8, "max_failure_fraction": 0.7})


def test_circuit_breaker_verdict_is_the_same_serial_and_on_a_process_pool(tmp_path, capsys):
    cfg, out = breaker_config(tmp_path)
    assert cli_run.main([cfg, "--serial"]) == 4
    pool = str(tmp_path / "pool.h5")
    assert cli_run.main([cfg, "--processes", "3", "--output", pool]) == 4
    assert digest_of(out, capsys) == digest_of(pool, capsys)
    steps = [c.steps for c in HDF5Store(out).read().chains]
    assert min(steps) < 40 == max(steps)  # some chains tripped, others ran to their budget
    assert cli_run.main([cfg, "--resume"]) == 4  # the verdict is in the store: resume gives it again
    assert digest_of(out, capsys) == digest_of(pool, capsys)


def test_a_killed_worker_process_is_replaced_and_the_campaign_completes_unchanged(tmp_path, capsys):
    cfg, out = write_config(tmp_path, steps=100, cost=0.06, replicas=1)  # ~6 s on the pool: the kill lands mid-run
    reference = reference_store(cfg)
    proc = subprocess.Popen([*CAMPAIGN, cfg, "--processes", "2"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(lambda: steps_in(out) >= 3)
        os.kill(pool_worker_pids(proc.pid)[0], signal.SIGKILL)
        _, err = proc.communicate(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "died (exit code -9); starting a new one" in err
    assert digest_of(out, capsys) == digest_of(reference, capsys)


def pool_worker_pids(master):
    """Pids of the spawned pool workers of process ``master``."""
    pids = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{pid}/cmdline", "rb") as fh:
                cmd = fh.read()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == master and b"spawn_main" in cmd:
            pids.append(int(pid))
    return sorted(pids)


def one_chain(tmp_path, fault, **sections):
    """One chain of 8 steps whose step 3 is a faulty candidate (fraction 0.04 of this seed)."""
    return write_config(tmp_path, steps=8, synthetic={"fault": fault, "fault_fraction": 0.04, "fault_sleep_s": 600.0},
                        chains={"scenes": [config_path("scenes", "small.yaml")],
                                "targets": [config_path("targets", "kink1_mid_45.yaml")], "replicas": 1}, **sections)


def test_a_candidate_that_kills_its_worker_is_quarantined(tmp_path, capsys):
    """A synthetic candidate that ends its process (like a segfault): the pool replaces the
    worker, tries the candidate once more, then consumes it as `crashed` and goes on."""
    cfg, out = one_chain(tmp_path, "exit")
    run = ccm(cfg, "--processes", "2")
    assert run.returncode == 0, run.stderr
    assert "died (exit code 77); starting a new one" in run.stderr
    state = HDF5Store(out).read()
    assert list(state.chains[0].history["status"]).index("crashed") == 3 and state.chains[0].steps == 8
    cols = state.evaluations.columns
    assert [s for s, step in zip(cols["status"], cols["step"]) if step == 3] == ["crashed", "crashed"]
    assert state.meta["strikes"] == {} and state.meta["reproducible"] is True  # no clock involved


def test_a_candidate_that_kills_its_worker_stops_a_futures_run_with_a_checkpoint(tmp_path, capsys):
    """ProcessPoolExecutor cannot say which task killed its process: every task in flight comes
    back lost and is sent again on a new executor; once one candidate saw 4 breaks the run
    stops with exit 5 and a checkpoint, and a resume on the built-in pool quarantines it."""
    cfg, out = one_chain(tmp_path, "exit")
    run = ccm(cfg, "--processes", "1", "--executor", "futures")
    assert run.returncode == cli_run.EXIT_WORKER_LOST, run.stderr
    assert run.stderr.count("starting a new executor") == 3 and "same candidate" in run.stderr
    assert "--executor futures --resume" in run.stderr
    state = HDF5Store(out).read()
    assert state.status == "worker_lost" and state.chains[0].steps == 3
    assert list(state.evaluations.columns["status"]).count("lost") >= 4
    reference = str(tmp_path / "ref.h5")
    assert cli_run.main([cfg, "--processes", "1", "--output", reference]) == 0
    assert cli_run.main([cfg, "--processes", "1", "--resume"]) == 0
    assert digest_of(out, capsys) == digest_of(reference, capsys)


@pytest.mark.slow  # ~50 s on a loaded 2-core machine: two worker processes restarted
def test_a_hung_evaluation_is_killed_tried_again_and_consumed_as_hung(tmp_path, capsys):
    cfg, out = one_chain(tmp_path, "hang", evaluation={"kill_after_s": 1.0})
    run = ccm(cfg, "--processes", "2")
    assert run.returncode == 0, run.stderr
    assert "evaluation ran past evaluation.kill_after_s = 1 s" in run.stderr
    state = HDF5Store(out).read()
    assert list(state.chains[0].history["status"]).index("hung") == 3 and state.chains[0].steps == 8
    assert state.meta["reproducible"] is False  # the wall clock decided a step
    capsys.readouterr()
    assert cli_report.main([out]) == 0
    assert "not reproducible" in capsys.readouterr().out


def test_resume_warns_when_versions_changed_and_records_them_per_run(tmp_path, capsys):
    import h5py
    import json as _json

    cfg, out = write_config(tmp_path, steps=12)
    assert cli_run.main([cfg, "--steps", "4"]) == 0
    assert "code_sha256" in HDF5Store(out).read().meta["runs"][-1]["versions"]
    with h5py.File(out, "r+") as f:  # as if an older numpy had written it
        meta = _json.loads(f.attrs["meta_json"])
        meta["versions"]["numpy"] = "1.0.0"
        f.attrs["meta_json"] = _json.dumps(meta)
    capsys.readouterr()
    assert cli_run.main([cfg, "--resume"]) == 0
    err = capsys.readouterr().err
    assert "warning: resuming with other versions" in err and "numpy: 1.0.0 -> " in err
    assert cli_run.main([cfg, "--resume"]) == 0  # now recorded: no warning
    assert "warning" not in capsys.readouterr().err


def test_a_lock_of_another_host_is_taken_over_only_with_force_unlock(tmp_path, capsys):
    import json as _json

    cfg, out = write_config(tmp_path, steps=4)
    with open(out + ".lock", "w") as fh:
        _json.dump({"host": "node-that-failed", "pid": 4242, "started": 0.0}, fh)
    assert cli_run.main([cfg]) == 2
    assert "pid 4242 on host node-that-failed" in capsys.readouterr().err and not os.path.exists(out)
    assert cli_run.main([cfg, "--force-unlock"]) == 0
    assert "took over the run lock of pid 4242 on node-that-failed" in capsys.readouterr().err
    assert not os.path.exists(out + ".lock")



def test_a_run_whose_lock_is_taken_over_mid_run_stops_with_code_6(tmp_path):
    """A second run took the lock over (--force-unlock) while the first still runs: the first
    stops at its next checkpoint without writing (exit code 6, the holder named) and leaves
    the other run's lock in place."""
    import json as _json
    import subprocess
    import time as _time

    from helpers import CAMPAIGN

    cfg, out = write_config(tmp_path, steps=400, cost=0.02, replicas=1, store={"checkpoint_interval_s": 0.2})
    run = subprocess.Popen([*CAMPAIGN, cfg, "--serial"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = _time.monotonic() + 60
    while not os.path.exists(out) and _time.monotonic() < deadline:
        _time.sleep(0.05)
    other = {"host": "node-b", "pid": 4242, "started": 0.0, "token": "e" * 32}
    with open(out + ".lock", "w") as fh:
        _json.dump(other, fh)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 6, err
    assert "no longer holds the run lock" in err and "pid 4242 on host node-b" in err
    assert _json.load(open(out + ".lock")) == other

def test_a_timeout_is_tried_again_and_digest_warns_once_it_decided_a_step(tmp_path, capsys):
    cfg, out = one_chain(tmp_path, "sleep", evaluation={"deadline_s": 0.05})
    assert cli_run.main([cfg]) == 0
    state = HDF5Store(out).read()
    cols = state.evaluations.columns
    assert [s for s, step in zip(cols["status"], cols["step"]) if step == 3] == ["timeout", "timeout"]
    assert state.chains[0].history["status"][3] == "timeout" and state.meta["reproducible"] is False
    capsys.readouterr()
    assert cli_report.main([out, "--digest"]) == 0
    captured = capsys.readouterr()
    assert len(captured.out.strip()) == 64 and "not reproducible" in captured.err


def test_mpi_info_names_the_library_and_the_launcher(tmp_path):
    run = ccm("mpi-info", "--json")
    assert run.returncode == 0, run.stderr
    import json as _json

    facts = _json.loads(run.stdout)
    assert facts["world_size"] == 1 and facts["launcher"] == "none (singleton)"
    assert facts["mpi_library"] and all(os.path.exists(p) for p in facts["library_files"])


@pytest.mark.parametrize("before", [{"enabled": True, "window": 5}, {"enabled": False, "window": 5}])
def test_resume_with_a_wider_circuit_breaker_window_continues_exactly(tmp_path, capsys, before):
    """A campaign run with a 5-step breaker window (or none), then resumed with a longer budget
    and a 50-step window: the chains in memory kept only 5 steps of history, but the store
    holds them all, so the resume neither fails nor differs from a fresh run of the final
    config."""
    cfg, out = write_config(tmp_path, steps=20, cost=0.0, replicas=1, circuit_breaker=before)
    assert cli_run.main([cfg, "--serial"]) == 0
    data = yaml.safe_load(open(cfg))
    data.update(circuit_breaker={"enabled": True, "window": 50}, stopping={"steps": 60})
    yaml.safe_dump(data, open(cfg, "w"))
    assert cli_run.main([cfg, "--serial", "--resume"]) == 0
    fresh = dict(data, output=str(tmp_path / "fresh.h5"))
    path = tmp_path / "fresh.yaml"
    path.write_text(yaml.safe_dump(fresh))
    assert cli_run.main([str(path), "--serial"]) == 0
    assert digest_of(out, capsys) == digest_of(fresh["output"], capsys)


def test_a_signal_while_the_workers_close_raises_nothing_and_releases_the_lock(tmp_path, monkeypatch):
    """SIGINT and SIGTERM arriving while the run shuts its workers down (after the last
    checkpoint) only set the stop flag: no KeyboardInterrupt, the lock is released, the
    campaign's outcome stands."""
    from campaign.service import transport

    closing = transport.SerialTransport.close

    def close_under_signals(self, grace_s=0.0):
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGINT)
        return closing(self, grace_s)

    monkeypatch.setattr(transport.SerialTransport, "close", close_under_signals)
    cfg, out = write_config(tmp_path, steps=5, cost=0.0, replicas=1)
    assert cli_run.main([cfg, "--serial"]) == 0
    assert not os.path.exists(out + ".lock")
    assert HDF5Store(out).read().status == "complete"
