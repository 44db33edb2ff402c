"""Master logic without MPI: dispatch, speculation, budgets, faults, circuit breaker, resume.

A fake transport returns finished evaluations in a shuffled order, so these
tests exercise the out-of-order paths that real workers produce, in-process.
"""

import random

import numpy as np
import pytest
import yaml

from campaign.service.config import resolve
from campaign.service.digest import digest
from campaign.service.evaluator import SyntheticEvaluator, Task, evaluate
from campaign.service.scheduler import (BROKEN, COMPLETE, INTERRUPTED, CircuitBreaker, Scheduler, breaker_message,
                                        build_drivers)
from campaign.service.store import MemoryStore, new_state
from campaign.service.transport import SerialTransport, run_task
from helpers import config_path


def campaign(tmp_path, **changes):
    """A small synthetic campaign config (4 chains by default), with section overrides."""
    data = {
        "version": 1,
        "name": "unit",
        "seed": 11,
        "evaluator": "synthetic",
        "chains": {
            "scenes": [config_path("scenes", "small.yaml")],
            "targets": [config_path("targets", "kink1_mid_45.yaml"), config_path("targets", "kink2_hook.yaml")],
            "replicas": 2,
        },
        "stopping": {"steps": 30},
        "store": {"checkpoint_interval_s": 1000.0},
    }
    for key, value in changes.items():
        data[key] = {**data[key], **value} if isinstance(data.get(key), dict) else value
    path = tmp_path / "unit.yaml"
    text = yaml.safe_dump(data)
    path.write_text(text)
    return resolve(data, str(path), text)


class ShuffledTransport:
    """``n`` workers; finished tasks come back in a random order, a random number at a time."""

    kind = "shuffled"

    def __init__(self, evaluator, n, seed=0, capacity=1, deadline_s=None):
        self.evaluator, self.capacity, self.deadline_s = evaluator, capacity, deadline_s
        self.workers = list(range(n))
        self.held = []
        self.rng = random.Random(seed)
        self.sent = 0

    def send(self, worker, task):
        self.held.append((worker, task))
        self.sent += 1

    def poll(self, timeout):
        if not self.held:
            return []
        self.rng.shuffle(self.held)
        k = self.rng.randint(1, len(self.held))
        out, self.held = self.held[:k], self.held[k:]
        return [(w, run_task(self.evaluator, t, self.deadline_s, w)) for w, t in out]

    def close(self, grace_s=0.0):
        return True

    def describe(self):
        return {"transport": self.kind, "workers": len(self.workers)}


def run_campaign(config, transport, store=None, state=None, stop=None):
    state = new_state(config) if state is None else state
    store = MemoryStore() if store is None else store
    sched = Scheduler(build_drivers(config, state), transport, state, store,
                      config.data["parallel"]["speculation"])
    outcome = sched.run(stop or (lambda: None))
    return outcome, store, sched


def test_any_worker_count_and_arrival_order_gives_the_serial_trajectory(tmp_path):
    config = campaign(tmp_path, chains={"replicas": 1, "targets": [config_path("targets", "kink1_mid_45.yaml")]},
                      stopping={"steps": 60})
    ev = SyntheticEvaluator()
    _, serial, _ = run_campaign(config, SerialTransport(ev, None))
    reference = digest(serial.read())
    sent = {}
    for n, seed in ((2, 1), (3, 2), (7, 3)):
        transport = ShuffledTransport(ev, n, seed)
        outcome, store, _ = run_campaign(config, transport)
        assert outcome == COMPLETE
        assert digest(store.read()) == reference, f"{n} workers"
        sent[n] = transport.sent
    # one chain and 7 workers: speculation evaluated more candidates than steps
    assert sent[7] > 61 + 1


def test_each_chain_runs_exactly_its_own_budget(tmp_path):
    config = campaign(tmp_path, stopping={"steps": 17})
    outcome, store, sched = run_campaign(config, ShuffledTransport(SyntheticEvaluator(), 3, seed=5))
    state = store.read()
    assert outcome == COMPLETE
    assert [rec.steps for rec in state.chains] == [17] * 4
    assert all(rec.done and rec.budget == 17 for rec in state.chains)
    used = np.asarray(state.evaluations.columns["used"])
    assert used.sum() == 4 * 17  # each consumed step logged once, as used
    # the best of every chain was re-evaluated once for its mesh and contact history, and once
    # at the verification fidelity (evaluation.verify_subcell, 2 by default)
    assert sum(state.evaluations.columns["detail"]) == 8
    assert all(rec.verified["step"] == rec.best["step"] and rec.verified["subcell"] == 2 for rec in state.chains)
    assert all(rec.detail["step"] == rec.best["step"] for rec in state.chains)


def test_speculation_limit_follows_free_slots(tmp_path):
    config = campaign(tmp_path)
    state = new_state(config)
    sched = Scheduler(build_drivers(config, state), ShuffledTransport(SyntheticEvaluator(), 6), state, MemoryStore())
    assert sched._speculation_limit(4) == 2  # 6 slots over 4 chains
    assert sched._speculation_limit(12) == 1  # never below one
    sched.speculation = 3
    assert sched._speculation_limit(1) == 3


@pytest.mark.parametrize(
    "fault, status",
    [("raise", "error"), ("nan", "non_finite"), ("sleep", "timeout")],
)
def test_faulty_evaluations_are_recorded_and_the_campaign_goes_on(tmp_path, fault, status):
    config = campaign(tmp_path, synthetic={"fault": fault, "fault_fraction": 0.15, "fault_sleep_s": 5.0},
                      evaluation={"deadline_s": 0.05})
    ev = SyntheticEvaluator.from_config(config.data["synthetic"])
    outcome, store, _ = run_campaign(config, SerialTransport(ev, 0.05))
    state = store.read()
    cols = state.evaluations.columns
    failed = [i for i, s in enumerate(cols["status"]) if s == status]
    assert outcome == COMPLETE and failed
    assert all(rec.steps == 30 for rec in state.chains)
    assert all(cols["message"][i] for i in failed if status != "non_finite")
    counts = {status for rec in state.chains for status in rec.history["status"]}
    assert status in counts and "converged" in counts
    if status == "timeout":
        assert state.meta["reproducible"] is False  # a wall-clock limit shaped the trajectory
        assert max(t1 - t0 for t0, t1 in zip(cols["t_start"], cols["t_end"])) < 1.0  # stopped cooperatively


def test_evaluate_never_raises():
    def broken(task, deadline_s):
        raise ZeroDivisionError("boom " * 100)

    task = Task(0, 1, 2, np.zeros((1, 5)), 1.0, 0, 0, parent=2)
    ev = evaluate(broken, task, None)
    assert ev.status == "error" and ev.objective is None and ev.parent == 2
    assert ev.extra["message"].startswith("ZeroDivisionError: boom") and len(ev.extra["message"]) <= 200


def test_circuit_breaker_stops_an_all_failing_campaign(tmp_path):
    config = campaign(tmp_path, synthetic={"fault": "raise", "fault_fraction": 1.0}, stopping={"steps": 1000},
                      circuit_breaker={"window": 20, "max_failure_fraction": 0.95})
    ev = SyntheticEvaluator.from_config(config.data["synthetic"])
    outcome, store, sched = run_campaign(config, SerialTransport(ev, None))
    assert outcome == BROKEN
    assert "4 of 4 chains stopped" in sched.message and "error: 80" in sched.message
    state = store.read()
    assert state.status == BROKEN and len(state.evaluations) == 4 * 20  # each chain stops after its window
    assert all(rec.done and rec.steps == 20 and rec.stop_reason.startswith("circuit breaker") for rec in state.chains)


class StatusHistory:
    """Just what the breaker reads of a chain: its recent statuses and its counts by status."""

    def __init__(self, statuses):
        self.statuses = statuses
        self.counts = {s: statuses.count(s) for s in set(statuses)}

    def recent_statuses(self, n):
        return self.statuses[-n:]


def test_circuit_breaker_tolerates_ordinary_failure_rates():
    breaker = CircuitBreaker(10, 0.9)
    statuses = (["converged"] + ["error"] * 4) * 10  # 8 of any 10 fail
    assert not any(breaker.done(StatusHistory(statuses[:i])) for i in range(len(statuses) + 1))
    assert not breaker.done(StatusHistory(["infeasible"] * 9))  # fewer steps than the window
    assert breaker.done(StatusHistory(statuses + ["not_converged"] * 9))  # 9 of the last 10


def test_circuit_breaker_counts_infeasible_designs_only_before_the_first_converged_one():
    breaker = CircuitBreaker(10, 0.9)
    assert breaker.done(StatusHistory(["infeasible"] * 10))  # nothing of this scene was ever analysed
    assert breaker.done(StatusHistory(["infeasible", "error"] * 5))
    assert not breaker.done(StatusHistory(["converged"] + ["infeasible"] * 30))  # the search, not the scene
    assert not breaker.done(StatusHistory(["converged"] + ["infeasible", "not_converged"] * 10))  # 5 of 10
    assert breaker.done(StatusHistory(["converged"] + ["infeasible"] + ["not_converged"] * 9))
    assert breaker.done(StatusHistory(["converged"] + ["timeout"] * 10))


def test_breaker_message_names_what_the_breaker_counted():
    from types import SimpleNamespace

    reason = CircuitBreaker(50, 0.95).reason

    def driver(chain_id, counts, stop_reason):
        return SimpleNamespace(chain_id=chain_id, chain=SimpleNamespace(counts=counts, stop_reason=stop_reason))

    analysed = driver(0, {"converged": 3, "infeasible": 500, "not_converged": 48}, reason)
    never = driver(1, {"infeasible": 50}, reason)
    fine = driver(2, {"converged": 40, "timeout": 99}, "step budget of 90 steps reached")
    message = breaker_message([analysed, fine])
    assert "1 of 2 chains stopped (0)" in message and "not_converged: 48" in message and "infeasible" not in message
    assert "infeasible: 50" in breaker_message([never, fine]) and "timeout" not in breaker_message([never, fine])


def test_mostly_infeasible_mutations_do_not_trip_a_chain_that_has_analysed_a_design(tmp_path):
    """80 % of the candidates infeasible against a breaker at 80 % of 10 steps: windows with 8 or
    more infeasible steps occur in every 200-step chain, yet only a chain whose first 10
    steps were all infeasible (nothing ever analysed) may trip, at step 10."""
    config = campaign(tmp_path, synthetic={"fault": "infeasible", "fault_fraction": 0.8},
                      circuit_breaker={"window": 10, "max_failure_fraction": 0.8}, stopping={"steps": 200})
    ev = SyntheticEvaluator.from_config(config.data["synthetic"])
    outcome, store, _ = run_campaign(config, SerialTransport(ev, None))
    state = store.read()
    ran = 0
    for rec in state.chains:
        statuses = [str(s) for s in rec.history["status"]]
        if rec.stop_reason.startswith("circuit breaker"):
            assert rec.steps == 10 and "converged" not in statuses
        else:
            assert rec.steps == 200 and rec.stop_reason.startswith("step budget")
            windows = [statuses[i:i + 10].count("infeasible") for i in range(len(statuses) - 9)]
            assert max(windows) >= 8  # the old rule would have stopped this chain
            ran += 1
    assert ran >= 1
    assert outcome == (COMPLETE if ran == len(state.chains) else BROKEN)


@pytest.mark.parametrize("fault_fraction, tripped", [(0.2, "none"), (0.5, "some"), (0.85, "all")])
def test_circuit_breaker_verdict_is_the_same_for_any_workers_arrival_order_and_resume(tmp_path, fault_fraction,
                                                                                      tripped):
    """Fault fractions around the threshold (0.7 of a window of 8): chains trip at steps that
    must not depend on how many workers ran, in which order outcomes arrived, or on a resume."""
    config = campaign(tmp_path, synthetic={"fault": "raise", "fault_fraction": fault_fraction},
                      circuit_breaker={"window": 8, "max_failure_fraction": 0.7}, stopping={"steps": 40})
    ev = SyntheticEvaluator.from_config(config.data["synthetic"])
    outcome, serial, _ = run_campaign(config, SerialTransport(ev, None))
    reference = digest(serial.read())
    verdict = [(rec.steps, rec.stop_reason) for rec in serial.read().chains]
    broken = [reason.startswith("circuit breaker") for _, reason in verdict]
    assert {"none": not any(broken), "some": any(broken) and not all(broken), "all": all(broken)}[tripped]
    assert outcome == (BROKEN if any(broken) else COMPLETE)
    for n, seed in ((2, 1), (3, 2), (7, 3), (16, 4)):
        got, store, _ = run_campaign(config, ShuffledTransport(ev, n, seed))
        assert got == outcome, f"{n} workers"
        assert [(rec.steps, rec.stop_reason) for rec in store.read().chains] == verdict
        assert digest(store.read()) == reference, f"{n} workers"
    polls = {"n": 0}

    def stop_soon():
        polls["n"] += 1
        return "test stop" if polls["n"] > 12 else None

    store = MemoryStore()
    assert run_campaign(config, ShuffledTransport(ev, 5, seed=6), store=store, stop=stop_soon)[0] == INTERRUPTED
    resumed, store, _ = run_campaign(config, ShuffledTransport(ev, 3, seed=7), store=store, state=store.read())
    assert resumed == outcome and digest(store.read()) == reference


def test_interrupt_then_resume_gives_the_uninterrupted_digest(tmp_path):
    config = campaign(tmp_path, stopping={"steps": 40})
    ev = SyntheticEvaluator()
    _, whole, _ = run_campaign(config, ShuffledTransport(ev, 3, seed=9))

    polls = {"n": 0}

    def stop_after_a_while():
        polls["n"] += 1
        return "test stop" if polls["n"] > 25 else None

    store = MemoryStore()
    outcome, _, _ = run_campaign(config, ShuffledTransport(ev, 3, seed=4), store=store, stop=stop_after_a_while)
    assert outcome == INTERRUPTED
    partial = store.read()
    assert partial.status == INTERRUPTED and 0 < sum(len(r.history) for r in partial.chains) < 160
    outcome, _, _ = run_campaign(config, ShuffledTransport(ev, 2, seed=8), store=store, state=partial)
    assert outcome == COMPLETE
    assert digest(store.read()) == digest(whole.read())


def test_history_holds_current_and_best_terms_and_counts(tmp_path):
    config = campaign(tmp_path, synthetic={"fault": "raise", "fault_fraction": 0.2})
    ev = SyntheticEvaluator.from_config(config.data["synthetic"])
    _, store, _ = run_campaign(config, SerialTransport(ev, None))
    rec = store.read().chains[0]
    h = rec.history
    assert h["best.total"][-1] == pytest.approx(h["best_objective"][-1])
    assert h["current.total"][-1] == pytest.approx(h["current_objective"][-1])
    assert sum(h[k][-1] for k in h if k.startswith("n_")) == rec.steps
    assert all(len(col) == rec.steps for col in h.values())  # rectangular
    first_best = int(np.nanargmin(h["objective"]))  # the chain keeps the first of equal bests
    assert rec.best["step"] == h["step"][first_best] and rec.best["objective"] == h["objective"][first_best]
    # every accepted design is stored with its path, and the last one is the current design
    assert [a["step"] for a in rec.accepted] == [s for s, a in zip(h["step"], h["accepted"]) if a]
    np.testing.assert_array_equal(rec.accepted[-1]["masks"], rec.state["current_masks"])
    assert all(len(a["path"]) > 1 for a in rec.accepted)


def test_progress_views_show_chains_workers_and_eta(tmp_path):
    import io

    from campaign.service.progress import LiveProgress, LogProgress, make_progress, summary_line

    config = campaign(tmp_path, stopping={"steps": 5}, synthetic={"fault": "raise", "fault_fraction": 0.3})
    ev = SyntheticEvaluator.from_config(config.data["synthetic"])
    _, _, sched = run_campaign(config, ShuffledTransport(ev, 2))
    view = sched.view()
    line = summary_line(view)
    assert "steps 20/20 (100.0%)" in line and "chains done 4/4" in line and "failures: error" in line
    log = io.StringIO()
    progress = make_progress("auto", 0.01, stream=log)  # not a terminal: log lines
    assert isinstance(progress, LogProgress)
    progress.update(view)
    progress.close()
    assert log.getvalue().count("steps 20/20") == 2
    live = LiveProgress(deadline_s=1.0, stream=io.StringIO())
    view["workers"] = {0: None, 1: 0.2, 2: 0.7, 3: 1.5}
    live.update(view)
    live.close()
    text = live.console.file.getvalue()
    assert "chains" in text and "workers" in text and "idle" in text and "1.5 s" in text


class DyingWorkerTransport(ShuffledTransport):
    """A worker that a faulty candidate kills: reported ``crashed``; with ``replace=False`` the
    worker is gone for good (an MPI rank), so the scheduler must stop."""

    def __init__(self, evaluator, n, seed=0, replace=True):
        super().__init__(evaluator, n, seed)
        self.replace, self.lost = replace, []

    def poll(self, timeout):
        from campaign.service.evaluator import failed_evaluation

        out = []
        for w, ev in super().poll(timeout):
            if ev.status == "error":  # the synthetic "raise" fault stands for a crash here
                ev = failed_evaluation(self.last_task(ev), "crashed", "worker died", w)
                if not self.replace:
                    self.lost.append(f"worker {w} died")
            out.append((w, ev))
        return out

    def send(self, worker, task):
        super().send(worker, task)
        self.tasks = getattr(self, "tasks", {})
        self.tasks[task.eval_id] = task

    def last_task(self, ev):
        return self.tasks[ev.extra["eval_id"]]


def test_a_candidate_that_kills_workers_is_consumed_as_crashed_and_resume_moves_past_it(tmp_path):
    config = campaign(tmp_path, synthetic={"fault": "raise", "fault_fraction": 0.1}, stopping={"steps": 20})
    ev = SyntheticEvaluator.from_config(config.data["synthetic"])
    outcome, store, _ = run_campaign(config, DyingWorkerTransport(ev, 3, seed=1))
    assert outcome == COMPLETE
    reference = store.read()
    crashed = sum(list(rec.history["status"]).count("crashed") for rec in reference.chains)
    assert crashed > 1 and list(reference.evaluations.columns["status"]).count("crashed") >= 2 * crashed
    # Workers that are not replaced: every crash stops the run (a checkpoint, the strike kept);
    # each resume gets further, and the end is the same campaign.
    store, state, runs = MemoryStore(), None, 0
    while True:
        runs += 1
        outcome, store, _ = run_campaign(config, DyingWorkerTransport(ev, 2, seed=runs, replace=False),
                                         store=store, state=state)
        state = store.read()
        if outcome == COMPLETE:
            break
        assert outcome == "worker_lost" and runs <= 4 * crashed + 2
    assert runs > 1 and digest(state) == digest(reference)


def useful_share_of(state):
    cols = state.evaluations.columns
    used = sum(cols["used"])
    spent = sum(1 for u, d in zip(cols["used"], cols["detail"]) if not d)
    return used / spent


def test_speculation_is_capped_so_that_at_least_80_percent_of_evaluations_are_used(tmp_path):
    from campaign.service.scheduler import useful_depth, useful_share

    assert useful_share(1, 0.5) == 1.0 and useful_share(2, 0.4) == pytest.approx(0.8)
    assert [useful_depth(p, 0.8) for p in (0.05, 0.1, 0.2, 0.39, 0.41)] == [10, 5, 3, 2, 1]
    config = campaign(tmp_path, stopping={"steps": 60})  # 4 chains on 16 workers
    ev = SyntheticEvaluator()
    _, capped, _ = run_campaign(config, ShuffledTransport(ev, 16, seed=3))
    fixed = campaign(tmp_path, stopping={"steps": 60}, parallel={"speculation": 4})
    _, uncapped, _ = run_campaign(fixed, ShuffledTransport(ev, 16, seed=3))
    assert digest(capped.read()) == digest(uncapped.read())  # speculation never changes results
    assert useful_share_of(capped.read()) >= 0.8 > useful_share_of(uncapped.read())


def test_checkpoints_after_every_result_give_the_same_campaign_and_keep_only_recent_rows(tmp_path):
    """Each checkpoint appends to the store what changed; the master keeps no stored row."""
    from campaign.service.store import HDF5Store

    config = campaign(tmp_path, synthetic={"fault": "raise", "fault_fraction": 0.2}, stopping={"steps": 25},
                      circuit_breaker={"window": 10})
    ev = SyntheticEvaluator.from_config(config.data["synthetic"])
    _, once, _ = run_campaign(config, ShuffledTransport(ev, 3, seed=2))
    store = HDF5Store(tmp_path / "often.h5")
    state = new_state(config)
    sched = Scheduler(build_drivers(config, state), ShuffledTransport(ev, 5, seed=3), state, store, "auto",
                      checkpoint_interval_s=0.0)
    kept = []
    write = store.write

    def noting_write(s):
        steps = max(len(d.chain.history["step"]) for d in sched.drivers.values())  # before the checkpoint
        write(s)
        kept.append((len(s.evaluations.columns["eval_id"]), len(s.evaluations.held), steps))
        store.last_write_s = 0.0  # no stretching of the interval: a checkpoint after every poll

    store.write = noting_write
    assert sched.run(lambda: None) == COMPLETE
    assert len(kept) > 30, len(kept)
    # in memory after a checkpoint: only outcomes not yet consumed, and the breaker's window of steps
    assert all(rows == held for rows, held, _ in kept) and max(h for _, h, _ in kept) > 0
    assert max(steps for *_, steps in kept[:-1]) <= 10 + 5  # the window + at most one poll's results
    back = store.read()
    assert digest(back) == digest(once.read())
    assert sorted(back.evaluations.columns["eval_id"]) == list(range(len(back.evaluations)))
    assert back.meta["n_evaluations"] == len(back.evaluations) == sched.next_eval_id


# -- the scheduler on the concurrent.futures Executor contract ------------------------
@pytest.fixture
def thread_executor_worker(monkeypatch):
    """Executor tasks evaluate in this process (a thread pool: no spawn, no signals)."""
    from campaign.service.transport import executor as transport

    def install(evaluator):
        monkeypatch.setitem(transport._WORKER, "evaluator", evaluator)
        monkeypatch.setitem(transport._WORKER, "deadline_s", None)

    return install


def test_an_executor_transport_gives_the_serial_campaign(tmp_path, thread_executor_worker):
    from concurrent.futures import ThreadPoolExecutor

    from campaign.service.transport import ExecutorTransport

    config = campaign(tmp_path, synthetic={"fault": "raise", "fault_fraction": 0.2})
    ev = SyntheticEvaluator.from_config(config.data["synthetic"])
    thread_executor_worker(ev)
    _, serial, _ = run_campaign(config, SerialTransport(ev, None))
    transport = ExecutorTransport(lambda: ThreadPoolExecutor(3), 3, capacity=2)
    outcome, store, _ = run_campaign(config, transport)
    assert outcome == COMPLETE and transport.close(5.0)
    assert digest(store.read()) == digest(serial.read())


def test_a_broken_executor_is_replaced_and_a_candidate_that_keeps_breaking_it_stops_the_run(
        tmp_path, thread_executor_worker, monkeypatch):
    from concurrent.futures import BrokenExecutor, ThreadPoolExecutor

    from campaign.service.scheduler import WORKER_LOST
    from campaign.service.transport import executor as transport_mod  # where ExecutorTransport finds the task

    config = campaign(tmp_path, stopping={"steps": 12})
    ev = SyntheticEvaluator()
    thread_executor_worker(ev)
    _, serial, _ = run_campaign(config, SerialTransport(ev, None))
    calls = {"n": 0}
    real_task = transport_mod.executor_task

    def breaks_twice(task, worker):  # the first two calls break the executor, like a dying process
        calls["n"] += 1
        if calls["n"] <= 2:
            raise BrokenExecutor("a worker process died")
        return real_task(task, worker)

    monkeypatch.setattr(transport_mod, "executor_task", breaks_twice)
    t = transport_mod.ExecutorTransport(lambda: ThreadPoolExecutor(2), 2)
    outcome, store, _ = run_campaign(config, t)
    assert outcome == COMPLETE and t.restarts >= 1 and not t.lost
    assert digest(store.read()) == digest(serial.read())  # lost tasks were sent again at no cost

    def chain0_step3_always_breaks(task, worker):
        if (task.chain_id, task.step) == (0, 3):
            raise BrokenExecutor("a worker process died")
        return real_task(task, worker)

    monkeypatch.setattr(transport_mod, "executor_task", chain0_step3_always_breaks)
    t = transport_mod.ExecutorTransport(lambda: ThreadPoolExecutor(2), 2, max_fruitless=3)
    outcome, store, sched = run_campaign(config, t)
    assert outcome == WORKER_LOST and t.restarts == 3 and "same candidate" in sched.message
    assert store.read().chains[0].steps == 3  # checkpointed up to the candidate


def test_an_executor_evaluation_past_kill_after_s_stops_the_run_as_hung(tmp_path, thread_executor_worker):
    from concurrent.futures import ThreadPoolExecutor

    from campaign.service.scheduler import WORKER_LOST
    from campaign.service.transport import ExecutorTransport

    config = campaign(tmp_path, synthetic={"fault": "hang", "fault_fraction": 0.1, "fault_sleep_s": 2.0})
    ev = SyntheticEvaluator.from_config(config.data["synthetic"])
    thread_executor_worker(ev)
    t = ExecutorTransport(lambda: ThreadPoolExecutor(2), 2, kill_after_s=0.3)
    outcome, store, sched = run_campaign(config, t)
    state = store.read()
    assert outcome == WORKER_LOST and "kill_after_s" in sched.message
    assert "hung" in state.evaluations.columns["status"] and len(state.meta["strikes"]) == 1


def test_screening_by_fidelity_is_deterministic_and_never_accepts_a_screened_design(tmp_path):
    """With ``evaluation.screen_margin`` a candidate whose cheap objective is too high is rejected on it:
    the trajectory is the same for any worker count and arrival order, screened candidates exist and
    none is accepted, and every accepted objective is the full one."""
    from campaign.service.evaluator import synthetic_terms

    config = campaign(tmp_path, stopping={"steps": 40}, evaluation={"screen_margin": 0.05})
    screening = SyntheticEvaluator()
    screening.screen_margin = 0.05
    serial = run_campaign(config, SerialTransport(screening, None))[1]
    reference = digest(serial.read())
    for n, seed in ((2, 1), (5, 2)):
        store = run_campaign(config, ShuffledTransport(screening, n, seed=seed))[1]
        assert digest(store.read()) == reference, f"{n} workers"
    state = serial.read()
    rows = state.evaluations.columns
    screened = [i for i, m in enumerate(rows["message"]) if str(m).startswith("screened out")]
    assert screened and all(rows["used"][i] for i in screened[:1])
    for rec in state.chains:
        for entry in rec.accepted:
            full = synthetic_terms(entry["masks"], entry["load"], rec.target)["total"]
            assert entry["objective"] == pytest.approx(full, rel=1e-12)
    # Without screening the same campaign is another trajectory (the cheap objective is recorded).
    plain = run_campaign(campaign(tmp_path, stopping={"steps": 40}), SerialTransport(SyntheticEvaluator(), None))[1]
    assert digest(plain.read()) != reference
