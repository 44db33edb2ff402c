"""Verdicts a clock decides: every one that a campaign consumes marks its store not
reproducible and is named in the store and the report; verdicts of fact (a process that
exited) and clock strikes that a later attempt made moot do not.

A scripted transport plays what :class:`~campaign.service.transport.MPITransport` reports
for a rank declared dead by heartbeat silence (a ``crashed`` outcome tagged with the
limit that decided it), in-process and without MPI.
"""

import pytest

from campaign.cli import report as cli_report
from campaign.service.evaluator import CRASHED, SyntheticEvaluator, failed_evaluation
from campaign.service.scheduler import COMPLETE
from campaign.service.store import MemoryStore
from campaign.service.transport import SerialTransport
from test_scheduler import campaign, run_campaign

HEARTBEAT = "parallel.heartbeat_timeout_s"


class ScriptedTransport(SerialTransport):
    """One worker; the attempts of chain 0 step 2 come back as ``script`` says, in turn.

    ``script`` items: ``"silence"`` (crashed, the worker declared dead by heartbeat
    silence), ``"exit"`` (crashed, the worker process exited: a fact) or ``"run"`` (the
    real evaluation).
    """

    def __init__(self, evaluator, script):
        super().__init__(evaluator, None)
        self.script = list(script)
        self.attempts = 0

    def poll(self, timeout):
        task = self._queue[0] if self._queue else None
        if task is None or (task.chain_id, task.step, task.detail) != (0, 2, False) or not self.script:
            return super().poll(timeout)
        self._queue.pop(0)
        self.attempts += 1
        what = self.script.pop(0)
        if what == "run":
            return [(0, self._run(task))]
        clock = HEARTBEAT if what == "silence" else ""
        message = "worker rank 1 is dead: nothing heard" if clock else "worker process 1 died (exit code 77)"
        return [(0, failed_evaluation(task, CRASHED, message, 0, clock))]

    def _run(self, task):
        from campaign.service.transport import run_task

        return run_task(self.evaluator, task, None, 0)


def scripted_run(tmp_path, script):
    config = campaign(tmp_path, stopping={"steps": 6})
    transport = ScriptedTransport(SyntheticEvaluator(), script)
    outcome, store, _ = run_campaign(config, transport)
    assert outcome == COMPLETE and transport.attempts == len(script)
    state = store.read()
    assert state.chains[0].history["status"][2] == ("converged" if script[-1] == "run" else CRASHED)
    return state


def test_a_candidate_consumed_as_crashed_by_heartbeat_silence_marks_the_store_and_names_the_verdict(tmp_path):
    meta = scripted_run(tmp_path, ["silence", "silence"]).meta
    assert meta["reproducible"] is False
    assert meta["wall_clock_verdicts"] == [f"chain 0 step 2: crashed ({HEARTBEAT})"]
    assert meta["wall_clock_verdict_count"] == 1


def test_a_real_crash_after_a_silence_strike_is_named_as_decided_by_that_strike(tmp_path):
    meta = scripted_run(tmp_path, ["silence", "exit"]).meta
    assert meta["reproducible"] is False
    assert meta["wall_clock_verdicts"] == [f"chain 0 step 2: crashed after an earlier attempt's crashed ({HEARTBEAT})"]


@pytest.mark.parametrize("script", [["exit", "exit"], ["silence", "run"]])
def test_crashes_of_fact_and_silence_strikes_made_moot_keep_the_store_reproducible(tmp_path, script):
    """Two exits are a fact about the candidate; a silence strike followed by a converged
    attempt consumed what a run without the strike consumes."""
    meta = scripted_run(tmp_path, script).meta
    assert meta["reproducible"] is True
    assert meta.get("wall_clock_verdicts", []) == [] and meta["clock_strikes"] == {}


def test_the_report_and_the_digest_name_the_clock_verdict(tmp_path, capsys):
    from campaign.service.store import HDF5Store

    state = scripted_run(tmp_path, ["silence", "silence"])
    path = str(tmp_path / "s.h5")
    HDF5Store(path).write(state)
    capsys.readouterr()
    assert cli_report.main([path, "--digest"]) == 0
    err = capsys.readouterr().err
    assert "not reproducible" in err and f"chain 0 step 2: crashed ({HEARTBEAT})" in err
    assert cli_report.main([path]) == 0
    assert f"chain 0 step 2: crashed ({HEARTBEAT})" in capsys.readouterr().out


def test_a_checkpoint_store_keeps_the_clock_strike_across_a_stop(tmp_path):
    """A run stopped after the silence strike (as exit 5 does) stores which limit made the
    strike, so that the resumed run names it when it consumes the candidate."""
    config = campaign(tmp_path, stopping={"steps": 6})
    store = MemoryStore()

    class StopAfterStrike(ScriptedTransport):
        @property
        def lost(self):
            return ["worker rank 1 is dead"] if self.attempts else []

    outcome, store, _ = run_campaign(config, StopAfterStrike(SyntheticEvaluator(), ["silence"]), store=store)
    assert outcome == "worker_lost"
    state = store.read()
    assert list(state.meta["clock_strikes"].values()) == [f"crashed ({HEARTBEAT})"]
    outcome, store, _ = run_campaign(config, ScriptedTransport(SyntheticEvaluator(), ["exit"]), store=store,
                                     state=state)
    assert outcome == COMPLETE
    meta = store.read().meta
    assert meta["reproducible"] is False and "after an earlier attempt's crashed" in meta["wall_clock_verdicts"][0]


@pytest.mark.parametrize("level, heartbeats", [("multiple", "builtin and futures"), ("serialized", "builtin only"),
                                               ("funneled", "none (evaluation.kill_after_s only)")])
def test_mpi_info_says_which_engines_send_heartbeats_at_the_thread_level(level, heartbeats):
    import json
    import os
    import subprocess

    from helpers import CAMPAIGN

    run = subprocess.run([*CAMPAIGN, "mpi-info", "--json"], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "MPI4PY_RC_THREAD_LEVEL": level})
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["heartbeats"] == heartbeats
