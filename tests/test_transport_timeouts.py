"""Timeouts that do not depend on the load of the moment.

* The cooperative deadline is measured on the evaluating thread's CPU time
  (``evaluation.deadline_clock: cpu``): threads competing for the same core or the
  GIL do not use it up; on the wall clock (``wall``) they do.
* A retried timeout goes to another worker, or (with one worker) after the work
  queued before it, so that two attempts do not meet the same load.
* A resume with another deadline says so in one line.
"""

import threading
import time

import numpy as np
import pytest
import yaml

from campaign.cli import run as cli_run
from campaign.service.evaluator import OK, TIMEOUT, SyntheticEvaluator, Task, evaluate
from campaign.service.scheduler import COMPLETE
from campaign.service.transport import run_task
from test_campaign_cli import write_config
from test_scheduler import campaign, run_campaign


def task(i=0):
    rng = np.random.default_rng(i)
    return Task(i, 0, 0, rng.uniform(0.0, 10.0, (3, 5)), 500.0, 0, 0)


class Spinners:
    """``n`` pure-Python threads that compete for the GIL (and the cores) while in use."""

    def __init__(self, n):
        self.stop = threading.Event()
        self.threads = [threading.Thread(target=self._spin, daemon=True) for _ in range(n)]

    def _spin(self):
        x = 0
        while not self.stop.is_set():
            x += 1

    def __enter__(self):
        for t in self.threads:
            t.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        for t in self.threads:
            t.join(5.0)


def timed(evaluator, deadline_s):
    t0 = time.monotonic()
    ev = evaluate(evaluator, task(), deadline_s)
    return ev.status, time.monotonic() - t0


def test_a_cpu_deadline_is_not_used_up_by_threads_competing_for_the_core():
    """0.15 s of this thread's CPU work against a 0.3 s deadline, with three spinning threads
    beside it: on the CPU clock it converges, though it took longer than the deadline in
    wall time (so a wall-clock deadline would have cut it off: the load shows)."""
    cpu = SyntheticEvaluator(cost_s=0.15, jitter=0.0, work="spin")
    cpu.clock = "cpu"
    assert timed(cpu, 0.3)[0] == OK  # unloaded
    with Spinners(3):
        status, took = timed(cpu, 0.3)
    assert status == OK and took > 0.3, took


def test_the_default_deadline_clock_is_cpu_and_a_synthetic_sleep_counts_what_it_asked_for(tmp_path):
    config = campaign(tmp_path, synthetic={"fault": "sleep", "fault_fraction": 1.0, "fault_sleep_s": 5.0})
    assert config.data["evaluation"]["deadline_clock"] == "cpu"
    from campaign.service.evaluator import build_evaluator

    evaluator = build_evaluator(config)
    status, took = timed(evaluator, 0.2)  # a sleep uses no CPU, but it stands for work: it times out
    assert status == TIMEOUT and 0.2 <= took < 2.0


class CountingClock:
    """A clock that advances 1 s at every reading: a deadline of k + 0.5 s allows k readings."""

    def __init__(self):
        self.now, self.readings = 0.0, 0

    def __call__(self):
        self.now += 1.0
        self.readings += 1
        return self.now


def test_the_solver_measures_its_deadline_on_the_clock_it_is_given():
    """``solver.analyze(clock=...)``: the deadline is read on that clock only (a counting clock
    cuts the analysis off after a fixed number of readings, whatever the wall clock says)."""
    import solver

    from helpers import cantilever_scene

    scene, _, _ = cantilever_scene(cells_x=12, cells_y=2, load_steps=4,
                                   effects={"geometric_nonlinearity": True})
    design = solver.Design(np.zeros((0, 5)), 2.0)
    free = solver.analyze(scene, design, deadline=600.0, clock=time.thread_time)
    assert free.status == "converged"
    clock = CountingClock()
    cut = solver.analyze(scene, design, deadline=3.5, clock=clock)  # the start, then three iterations
    assert cut.status == TIMEOUT and clock.readings == 5, (cut.status, clock.readings)


class FifoTransport:
    """``n`` workers; the oldest task in flight finishes first, one per poll. Records the
    worker of every attempt."""

    kind = "fifo"
    capacity = 1

    def __init__(self, evaluator, n, deadline_s):
        self.evaluator, self.deadline_s = evaluator, deadline_s
        self.workers = list(range(n))
        self.queue, self.attempts = [], []

    def send(self, worker, task):
        self.queue.append((worker, task))
        self.attempts.append(((task.chain_id, task.step, task.parent), worker))

    def poll(self, timeout):
        if not self.queue:
            return []
        worker, task = self.queue.pop(0)
        return [(worker, run_task(self.evaluator, task, self.deadline_s, worker))]

    def close(self, grace_s=0.0):
        return True

    def describe(self):
        return {"transport": self.kind, "workers": len(self.workers)}


def timeout_campaign(tmp_path, workers):
    """Campaign whose faulty candidates (a fifth) sleep past a 10 ms deadline: every one
    times out twice and is consumed as ``timeout``."""
    config = campaign(tmp_path, synthetic={"fault": "sleep", "fault_fraction": 0.2, "fault_sleep_s": 1.0},
                      stopping={"steps": 12}, circuit_breaker={"enabled": False})
    evaluator = SyntheticEvaluator.from_config(config.data["synthetic"])
    transport = FifoTransport(evaluator, workers, 0.01)
    outcome, store, _ = run_campaign(config, transport)
    assert outcome == COMPLETE
    cols = store.read().evaluations.columns
    timed_out = {(c, s) for c, s, st in zip(cols["chain"], cols["step"], cols["status"]) if st == TIMEOUT}
    assert len(timed_out) >= 3, "the campaign must retry some timeouts"
    return transport, timed_out


def attempts_of(transport, chain, step):
    return [(i, w) for i, ((c, s, _), w) in enumerate(transport.attempts) if (c, s) == (chain, step)]


def test_a_timed_out_candidate_is_tried_again_on_another_worker(tmp_path):
    transport, timed_out = timeout_campaign(tmp_path, 2)
    for chain, step in timed_out:
        tries = attempts_of(transport, chain, step)
        workers = [w for _, w in tries]
        assert len(tries) >= 2 and workers[0] != workers[1], (chain, step, tries)


def test_with_one_worker_a_timed_out_candidate_waits_for_the_work_queued_before_it(tmp_path):
    """Four chains, one worker: between a candidate's timeout and its second attempt the
    worker evaluates the next candidate of every other chain that still has one."""
    transport, timed_out = timeout_campaign(tmp_path, 1)
    waited = 0
    for chain, step in timed_out:
        (first, _), (second, _) = attempts_of(transport, chain, step)[:2]
        between = {c for (c, _, _), _ in transport.attempts[first + 1:second]}
        still_working = {c for (c, _, _), _ in transport.attempts[second:]} - {chain}
        assert chain not in between and still_working <= between, (chain, step, between, still_working)
        waited += bool(between)
    assert waited >= 2


def test_the_same_campaign_with_independent_retries_gives_the_serial_digest(tmp_path):
    from campaign.service.digest import digest
    from campaign.service.transport import SerialTransport

    config = campaign(tmp_path, synthetic={"fault": "sleep", "fault_fraction": 0.2, "fault_sleep_s": 1.0},
                      stopping={"steps": 12}, circuit_breaker={"enabled": False})
    evaluator = SyntheticEvaluator.from_config(config.data["synthetic"])
    _, serial, _ = run_campaign(config, SerialTransport(evaluator, 0.01))
    for n in (1, 2, 3):
        _, store, _ = run_campaign(config, FifoTransport(evaluator, n, 0.01))
        assert digest(store.read()) == digest(serial.read()), n


@pytest.mark.parametrize("change, named", [
    ({"deadline_s": 20.0}, "evaluation.deadline_s: 30.0 -> 20.0"),
    ({"deadline_clock": "wall"}, "evaluation.deadline_clock: cpu -> wall"),
    ({"kill_after_s": 100.0}, "evaluation.kill_after_s: 900.0 -> 100.0"),
])
def test_a_resume_with_another_deadline_warns_in_one_line(tmp_path, capsys, change, named):
    cfg, out = write_config(tmp_path, steps=5, cost=0.0, replicas=1, evaluation={"deadline_s": 30.0})
    assert cli_run.main([cfg, "--serial"]) == 0
    data = yaml.safe_load(open(cfg))
    data["stopping"]["steps"] = 8
    yaml.safe_dump(data, open(cfg, "w"))
    capsys.readouterr()
    assert cli_run.main([cfg, "--serial", "--resume"]) == 0
    assert "deadline" not in capsys.readouterr().err  # the same deadline: no warning
    data["stopping"]["steps"] = 10
    data["evaluation"].update(change)
    yaml.safe_dump(data, open(cfg, "w"))
    assert cli_run.main([cfg, "--serial", "--resume"]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "deadline" in line]
    assert len(warnings) == 1 and named in warnings[0], warnings
