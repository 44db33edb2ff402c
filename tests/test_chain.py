"""The ask/tell hill-climber chain, its stopping rules and restarts, on a cheap analytic problem."""

import copy
import math
import pickle

import numpy as np
import pytest

from campaign.search.chain import Candidate, Evaluation, HillClimberChain
from campaign.search.design_space import DesignSpace
from campaign.search.mutation import MutationSettings, mutate
from campaign.search.stopping import (
    AnyOf,
    RestartPolicy,
    StallPatience,
    StepBudget,
    TargetObjective,
    stopping_from_mapping,
)
from solver.inputs.errors import InputError

SPACE = DesignSpace((0.0, 10.0, 0.0, 8.0), grid=(2, 2))
MUTATION = MutationSettings(probability=0.15)
LO, HI = SPACE.vector_bounds(4)
GOAL = LO + (HI - LO) * np.random.default_rng(99).random(len(LO))  # fixed optimum


def evaluate(cand):
    """Analytic stand-in for the FE analysis: a bowl; a pseudo-random fifth of the
    designs fail (a deterministic function of the design, like a real solver)."""
    v = DesignSpace.to_vector(cand.design)
    h = float(np.sum(v * np.arange(1, len(v) + 1)) * 7919.0) % 1.0
    if h < 0.12:
        return cand.evaluation("not_converged")
    if h < 0.17:
        return cand.evaluation("inverted_element")
    if h < 0.20:  # "converged" but the objective is NaN
        return cand.evaluation("converged", float("nan"))
    f = float(np.sum(((v - GOAL) / (HI - LO)) ** 2))
    return cand.evaluation("converged", f, {"total": f}, {"note": "fake"})


def non_increasing(a):
    return bool(np.all(a[1:] <= a[:-1]))  # also fine with +inf


def make_chain(seed=5, chain_id=3, steps=150, stopping=None, restart=None, initial=None):
    stop = StepBudget(steps) if stopping is None else stopping
    start = SPACE.initial_design() if initial is None else initial
    return HillClimberChain(chain_id, seed, SPACE, MUTATION, start, stop, restart)


def run(chain, k=1, shuffle=None, evaluator=evaluate):
    """Batch driver: propose k, evaluate all, tell all (optionally shuffled)."""
    while True:
        cands = chain.propose(k)
        if not cands:
            return chain
        evs = [evaluator(c) for c in cands]
        if shuffle is not None:
            shuffle.shuffle(evs)
        chain.tell(evs)


def run_async(chain, k, rng, evaluator=evaluate):
    """Keep k proposals in flight, deliver outcomes one at a time in random order,
    including outcomes of proposals the chain has meanwhile discarded."""
    inflight = []
    while True:
        if not chain.done:
            inflight += [evaluator(c) for c in chain.propose(max(1, k - len(chain.pending_steps)))]
        if not inflight:
            return chain
        chain.tell([inflight.pop(rng.integers(len(inflight)))])


def assert_same_state(a, b):
    assert a.keys() == b.keys()
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, dict):
            assert_same_state(x, y)
        elif isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, key
            if x.dtype.kind == "f":
                assert np.array_equal(x, y, equal_nan=True), key
            else:
                assert np.array_equal(x, y), key
        elif isinstance(x, float) and math.isnan(x):
            assert math.isnan(y), key
        else:
            assert x == y, key


def test_first_proposal_is_the_initial_design_then_seeded_mutations():
    chain = make_chain()
    c = chain.propose(3)
    assert [x.step for x in c] == [0, 1, 2]
    assert c[0].kind == "initial" and c[0].design is chain.initial_design
    for x in c[1:]:
        seq = np.random.SeedSequence(5, spawn_key=(3, x.step))
        want = mutate(chain.initial_design, SPACE, np.random.Generator(np.random.PCG64(seq)), MUTATION)
        assert np.array_equal(x.design.masks, want.masks) and x.design.load == want.load
        assert x.kind == "mutation" and x.parent == 0
    assert [x.step for x in chain.propose(2)] == [3, 4]  # continues after what is in flight


def test_same_seed_same_trajectory_other_seed_differs():
    a, b, c = run(make_chain()), run(make_chain()), run(make_chain(seed=6))
    assert_same_state(a.state_dict(), b.state_dict())
    assert not np.array_equal(a.history["objective"], c.history["objective"], equal_nan=True)
    d = run(make_chain(chain_id=4))
    assert not np.array_equal(a.history["objective"], d.history["objective"], equal_nan=True)


@pytest.mark.parametrize("k, shuffled", [(8, False), (3, True), (8, True), (40, True)])
def test_any_batch_size_gives_the_serial_trajectory(k, shuffled):
    serial = run(make_chain(), k=1)
    batched = run(make_chain(), k=k, shuffle=np.random.default_rng(k) if shuffled else None)
    assert serial.step == batched.step == 150
    assert_same_state(serial.state_dict(), batched.state_dict())
    h = serial.history
    assert h["accepted"][1:].sum() >= 5  # the test exercises acceptances and discards
    assert (h["status"] != "converged").sum() >= 5


@pytest.mark.parametrize("k", [2, 5, 16])
def test_async_delivery_with_stale_outcomes_gives_the_serial_trajectory(k):
    serial = run(make_chain(steps=120))
    chain = run_async(make_chain(steps=120), k, np.random.default_rng(k))
    assert_same_state(serial.state_dict(), chain.state_dict())


def test_current_objective_never_increases_and_failures_are_never_accepted():
    chain = run(make_chain(steps=300))
    h = chain.history
    cur = h["current_objective"]
    assert non_increasing(cur)
    assert cur[-1] < 0.5 * cur[0]  # the climber climbs
    failed = h["status"] != "converged"
    assert failed.sum() > 10 and not np.any(h["accepted"] & failed)
    assert np.all(np.isnan(h["objective"][failed]))
    assert np.all(h["current_objective"][h["accepted"]] == h["objective"][h["accepted"]])
    assert sum(chain.counts.values()) == chain.step == len(h["step"])
    assert set(chain.counts) == {"converged", "not_converged", "inverted_element", "non_finite"}
    assert chain.best_objective == chain.current_objective == np.nanmin(h["objective"])
    assert h["objective"][chain.best_step] == chain.best_objective
    assert evaluate(Candidate(3, 0, chain.best_design)).objective == chain.best_objective
    assert chain.current_terms == {"total": chain.current_objective}


def test_converged_without_finite_objective_counts_as_non_finite():
    chain = make_chain(steps=3)
    c = chain.propose(3)
    chain.tell([c[0].evaluation("converged", 1.0), c[1].evaluation("converged", None),
                c[2].evaluation("converged", float("inf"))])
    assert chain.counts == {"converged": 1, "non_finite": 2}
    assert list(chain.history["status"]) == ["converged", "non_finite", "non_finite"]
    assert chain.current_objective == 1.0 and not chain.history["accepted"][1:].any()


@pytest.mark.parametrize("stop_at", [1, 37, 80])
@pytest.mark.parametrize("k", [1, 6])
def test_resume_from_state_dict_reproduces_the_trajectory(stop_at, k):
    full = run(make_chain(steps=120), k=k)
    part = run(make_chain(steps=stop_at), k=k)
    part.propose(4)  # proposals in flight at the checkpoint are simply lost
    state = pickle.loads(pickle.dumps(part.state_dict()))
    resumed = HillClimberChain.from_state_dict(state, SPACE, MUTATION, StepBudget(120))
    assert resumed.pending_steps == [] and resumed.step == stop_at
    run(resumed, k=k)
    assert_same_state(full.state_dict(), resumed.state_dict())


def test_a_chain_that_forgets_its_stored_history_continues_the_same_trajectory():
    full = run(make_chain(steps=120), k=3)
    part = run(make_chain(steps=70), k=3)
    part.forget_history(25)  # a store holds the first 45 rows
    assert part.history_start == 45 and list(part.history["step"]) == list(range(45, 70))
    assert part.recent_statuses(25) == list(full.history["status"][45:70])
    with pytest.raises(ValueError, match="25 kept"):
        part.recent_statuses(26)  # a rule that needs more than was kept must not see a short window
    state = pickle.loads(pickle.dumps(part.state_dict()))
    assert state["history_start"] == 45
    resumed = HillClimberChain.from_state_dict(state, SPACE, MUTATION, StepBudget(120))
    run(resumed, k=3)
    got = resumed.state_dict()
    assert got.pop("history_start") == 45
    expected = full.state_dict()
    expected["history"] = {k: v[45:] for k, v in expected["history"].items()}
    assert_same_state(expected, got)
    with pytest.raises(ValueError, match="from step 44"):
        HillClimberChain.from_state_dict({**state, "history_start": 44}, SPACE, MUTATION)


def test_state_dict_is_plain_data():
    state = run(make_chain(steps=20)).state_dict()
    for key, value in state.items():
        assert isinstance(value, (int, float, str, dict, np.ndarray)), key
    assert set(state["history"]) == {"step", "status", "objective", "current_objective", "best_objective",
                                     "accepted", "epoch"}
    with pytest.raises(ValueError):
        HillClimberChain.from_state_dict({**state, "version": 99}, SPACE, MUTATION)


def test_rejected_initial_design_any_scored_candidate_improves():
    initial = SPACE.initial_design()

    def reject_start(c):
        same = np.array_equal(c.design.masks, initial.masks) and c.design.load == initial.load
        return c.evaluation("infeasible") if same else evaluate(c)

    chain = run(make_chain(steps=60, initial=initial), k=4, evaluator=reject_start)
    h = chain.history
    assert h["status"][0] == "infeasible" and not h["accepted"][0]
    assert h["current_objective"][0] == math.inf
    first = np.flatnonzero(h["status"] == "converged")[0]
    assert h["accepted"][first] and h["current_objective"][first] == h["objective"][first]
    assert math.isfinite(chain.current_objective)


def test_tell_report_and_errors():
    chain = make_chain(steps=50)
    cands = chain.propose(6)
    evs = [evaluate(c) for c in cands]
    report = chain.tell(evs[3:])  # early arrivals are buffered only
    assert report.consumed == () and chain.step == 0
    report = chain.tell(evs[:3])
    assert report.consumed[0] == 0 and set(report.consumed) | set(report.discarded) == set(range(6))
    assert chain.tell([evs[0]]).ignored == (0,)  # already consumed
    with pytest.raises(ValueError):
        chain.tell([Evaluation(3, 999, "converged", 1.0)])
    with pytest.raises(ValueError):
        chain.tell([Evaluation(7, 0, "converged", 1.0)])
    with pytest.raises(ValueError):
        chain.propose(0)


def test_superseded_outcome_is_ignored_by_parent():
    chain = make_chain(steps=50)
    c = chain.propose(3)
    chain.tell([evaluate(c[0])])
    # make step 1 an improvement, so step 2 (old parent) is discarded
    rep = chain.tell([c[1].evaluation("converged", -1.0)])
    assert rep.consumed == (1,) and rep.discarded == (2,)
    new2 = chain.propose(1)[0]
    assert new2.step == 2 and new2.parent == 1
    assert chain.tell([evaluate(c[2])]).ignored == (2,)
    assert chain.tell([evaluate(new2)]).consumed == (2,)


# -- stopping rules -----------------------------------------------------------------


def test_step_budget_is_exact_and_caps_proposals():
    chain = make_chain(steps=10)
    cands = chain.propose(100)
    assert len(cands) == 10 and chain.propose(5) == []
    chain.tell([evaluate(c) for c in cands])
    run(chain)
    assert chain.step == 10 and chain.done and chain.stop_reason == "step budget of 10 steps reached"
    assert chain.propose(1) == [] and chain.pending_steps == []


def test_stall_patience():
    def flat(c):
        return c.evaluation("converged", 1.0)

    chain = run(make_chain(stopping=StepBudget(500) | StallPatience(25)), k=7, evaluator=flat)
    assert chain.step == 26  # the anchor, then 25 steps that do not improve strictly
    assert chain.stop_reason == "no improvement in 25 steps"


def test_target_objective_and_combined_reasons():
    reference = run(make_chain(steps=400)).history["best_objective"]
    target = float(reference[120])
    first = int(np.argmax(reference <= target))  # first step reaching it
    rule = AnyOf(StepBudget(400), TargetObjective(target))
    chain = run(make_chain(stopping=rule), k=5)
    assert chain.step == first + 1 and chain.best_objective <= target
    assert chain.stop_reason == f"objective reached the target {target:g}"
    assert rule.step_limit == 400 and " or " in rule.reason


def test_stopping_from_mapping():
    rule = stopping_from_mapping({"steps": 100, "stall": 10, "target": 0.1})
    assert [type(r).__name__ for r in rule.rules] == ["StepBudget", "StallPatience", "TargetObjective"]
    assert isinstance(stopping_from_mapping({"steps": 5}), StepBudget)
    for bad in ({}, {"steps": 0}, {"steps": 10, "stall": 1.5}, {"steps": 10, "wall": 3}, [10]):
        with pytest.raises(InputError):
            stopping_from_mapping(bad)


def test_resume_with_a_larger_budget_continues():
    chain = run(make_chain(steps=30))
    assert chain.done
    more = HillClimberChain.from_state_dict(copy.deepcopy(chain.state_dict()), SPACE, MUTATION, StepBudget(60))
    assert not more.done and run(more).step == 60
    assert_same_state(run(make_chain(steps=60)).state_dict(), more.state_dict())


# -- restarts -----------------------------------------------------------------------


def never_converges(c):
    return c.evaluation("not_converged")


def test_restart_when_nothing_converges():
    policy = RestartPolicy(after=10, max_restarts=3)
    chain = make_chain(steps=80, restart=policy)
    kinds = []
    while cands := chain.propose(1):
        kinds.append(cands[0].kind)
        chain.tell([never_converges(cands[0])])
    assert chain.restarts == 3
    assert [i for i, k in enumerate(kinds) if k != "mutation"] == [0, 10, 20, 30]
    assert list(np.unique(chain.history["epoch"], return_counts=True)[1]) == [10, 10, 10, 50]
    # the re-drawn design is a pure function of (seed, chain id, restart index)
    want = policy.draw(chain.initial_design, SPACE, 5, 3, 3)
    assert np.array_equal(chain.current_design.masks, want.masks) and chain.current_design.load == want.load
    other = policy.draw(chain.initial_design, SPACE, 5, 3, 2)
    assert not np.array_equal(want.masks, other.masks)


def test_restart_when_no_meaningful_improvement():
    def flat(c):
        return c.evaluation("converged", 1.0)

    chain = run(make_chain(steps=40, restart=RestartPolicy(after=15, min_improvement=0.05)), evaluator=flat)
    assert chain.restarts == 2
    # with min_improvement = 0 a scored anchor is meaningful already: no restart
    chain = run(make_chain(steps=40, restart=RestartPolicy(after=15, min_improvement=0.0)), evaluator=flat)
    assert chain.restarts == 0


def test_improving_chain_does_not_restart():
    chain = run(make_chain(steps=200, restart=RestartPolicy(after=50, min_improvement=0.05)))
    assert chain.restarts == 0


@pytest.mark.parametrize("k", [4, 9])
def test_restarts_are_batch_size_invariant_and_resumable(k):
    def flaky(c):  # converges only for part of the space: restarts happen and then progress
        return never_converges(c) if c.design.load > 300 else evaluate(c)

    def policy():
        return RestartPolicy(after=12, min_improvement=0.2, max_restarts=4)

    serial = run(make_chain(steps=140, restart=policy()), evaluator=flaky)
    assert serial.restarts >= 1
    batched = run_async(make_chain(steps=140, restart=policy()), k, np.random.default_rng(k), evaluator=flaky)
    assert_same_state(serial.state_dict(), batched.state_dict())
    part = run(make_chain(steps=50, restart=policy()), k=k, evaluator=flaky)
    resumed = HillClimberChain.from_state_dict(part.state_dict(), SPACE, MUTATION, StepBudget(140), policy())
    assert_same_state(serial.state_dict(), run(resumed, k=k, evaluator=flaky).state_dict())
    # within an epoch the current objective never increases
    h = serial.history
    for e in np.unique(h["epoch"]):
        assert non_increasing(h["current_objective"][h["epoch"] == e])


def test_restart_policy_from_mapping():
    p = RestartPolicy.from_mapping({"after": 100, "min_improvement": 0.1, "max_restarts": 2})
    assert (p.after, p.min_improvement, p.max_restarts) == (100, 0.1, 2)
    assert RestartPolicy.from_mapping(None) is None and RestartPolicy.from_mapping(False) is None
    for bad in ({}, {"after": 0}, {"after": 5, "min_improvement": 1.0}, {"after": 5, "x": 1}):
        with pytest.raises(InputError):
            RestartPolicy.from_mapping(bad)


def test_an_outcome_scored_at_a_prefix_keeps_the_design_at_that_load():
    # objective.best_prefix: the evaluator scores a design at a fraction of its load; the
    # chain keeps (current and best) the design at that load, masks unchanged.
    chain = make_chain(steps=3)
    (first,) = chain.propose(1)
    chain.tell([Evaluation(chain.chain_id, first.step, "converged", 5.0, None, {}, first.parent, 0.5)])
    assert chain.current_design.load == pytest.approx(0.5 * first.design.load)
    assert chain.best_design.load == pytest.approx(0.5 * first.design.load)
    assert np.array_equal(chain.current_design.masks, first.design.masks)
    (second,) = chain.propose(1)
    assert second.design.load != first.design.load or not np.array_equal(second.design.masks, first.design.masks)
    chain.tell([Evaluation(chain.chain_id, second.step, "converged", 1.0, None, {}, second.parent, 0.25)])
    assert chain.best_design.load == pytest.approx(0.25 * second.design.load)


def test_after_a_migration_only_accepted_steps_become_the_best():
    # A chain whose own best is 10 adopts a donor's design of objective 1. A later step of
    # objective 5 is worse than the current design: rejected, and not the chain's best
    # either (it never held it); a step of 0.5 is accepted and is the best.
    from campaign.search.portfolio import Migration

    chain = make_chain(steps=10)
    (first,) = chain.propose(1)
    chain.tell([first.evaluation("converged", 10.0)])
    donor = SPACE.initial_design()
    chain.adopt(donor, 1.0, {"total": 1.0}, Migration(chain.chain_id, 9, chain.step, 1.0))
    (worse,) = chain.propose(1)
    chain.tell([worse.evaluation("converged", 5.0)])
    assert chain.current_objective == 1.0 and chain.best_objective == 10.0 and chain.best_step == first.step
    (better,) = chain.propose(1)
    chain.tell([better.evaluation("converged", 0.5)])
    assert chain.best_objective == 0.5 and chain.best_step == better.step


ADAPTIVE = MutationSettings(probability=0.15, adapt_window=10)


def adaptive_chain(steps=150, seed=5):
    return HillClimberChain(3, seed, SPACE, ADAPTIVE, SPACE.initial_design(), StepBudget(steps))


def test_one_fifth_rule_scale_against_hand_values():
    from campaign.search.mutation import SCALE_BOUNDS, adapted_scale

    assert adapted_scale(1.0, 2, 10) == pytest.approx(1.0)  # exactly 1/5: unchanged
    assert adapted_scale(1.0, 0, 10) == pytest.approx(math.exp(-0.25))
    assert adapted_scale(1.0, 6, 10) == pytest.approx(math.exp(0.5))
    assert adapted_scale(3.9, 10, 10) == SCALE_BOUNDS[1] and adapted_scale(0.07, 0, 10) == SCALE_BOUNDS[0]


def test_one_fifth_rule_shrinks_the_steps_of_a_chain_that_never_improves():
    # Every mutation is rejected: after each window of 10 the steps shrink by exp(-1/4), so
    # after 40 mutation steps a mutated variable moves exp(-1) as far as at the start.
    chain = adaptive_chain(steps=42)
    first = chain.propose(1)[0]
    chain.tell([first.evaluation("converged", 1.0)])
    while not chain.done:
        (c,) = chain.propose(1)
        chain.tell([c.evaluation("converged", 2.0)])
    assert chain.step_scale == pytest.approx(math.exp(-1.0))
    assert chain.state_dict()["step_scale"] == chain.step_scale
    # The candidates are drawn with the scaled steps: the same generator, moves exp(-1) as large.
    from campaign.search.mutation import mutate

    base = mutate(chain.current_design, SPACE, chain.rng(999), ADAPTIVE)
    small = mutate(chain.current_design, SPACE, chain.rng(999), ADAPTIVE.scaled(chain.step_scale))
    v0, vb, vs = (DesignSpace.to_vector(d) for d in (chain.current_design, base, small))
    moved = (vb != v0) & (vs != v0) & (vb > LO) & (vb < HI) & (vs > LO) & (vs < HI)
    moved[4::5] = False  # the flip of s is not scaled
    assert moved.any() and np.allclose((vs - v0)[moved], math.exp(-1.0) * (vb - v0)[moved])


@pytest.mark.parametrize("k", [3, 16])
def test_one_fifth_rule_keeps_every_batch_size_and_a_resume_on_the_serial_trajectory(k):
    serial = run(adaptive_chain(), k=1)
    assert serial.step_scale != 1.0  # the rule acted
    batched = run(adaptive_chain(), k=k, shuffle=np.random.default_rng(k))
    assert_same_state(serial.state_dict(), batched.state_dict())
    half = run(adaptive_chain(steps=75), k=k)
    resumed = HillClimberChain.from_state_dict(copy.deepcopy(half.state_dict()), SPACE, ADAPTIVE, StepBudget(150))
    assert_same_state(serial.state_dict(), run(resumed, k=k).state_dict())


def prefix_evaluate(cand):
    """``evaluate``, but scored at a prefix: the start design and a pseudo-random third of the
    others at 0.6 of their load."""
    ev = evaluate(cand)
    v = DesignSpace.to_vector(cand.design)
    if ev.status == "converged" and (cand.kind != "mutation"
                                     or float(np.sum(v * np.arange(3, len(v) + 3)) * 104729.0) % 1.0 < 0.33):
        return Evaluation(ev.chain_id, ev.step, ev.status, ev.objective, ev.terms, ev.extra, ev.parent, 0.6)
    return ev


@pytest.mark.parametrize("k", [4, 16])
def test_outcomes_scored_at_a_prefix_keep_every_batch_size_on_the_serial_trajectory(k):
    # The start design itself may be kept at a smaller load: proposals drawn from it at its
    # old load are drawn again, as after an acceptance.
    serial = run(make_chain(steps=80), k=1, evaluator=prefix_evaluate)
    batched = run(make_chain(steps=80), k=k, shuffle=np.random.default_rng(k), evaluator=prefix_evaluate)
    assert_same_state(serial.state_dict(), batched.state_dict())
    assert serial.current_design.load != SPACE.initial_design().load
