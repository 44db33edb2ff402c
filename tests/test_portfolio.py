"""The portfolio policy: decisions from consumed outcomes only, the same for any worker count."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from campaign.search.portfolio import Portfolio
from campaign.service.digest import NONDETERMINISTIC_HISTORY, digest
from campaign.service.evaluator import SyntheticEvaluator
from campaign.service.scheduler import COMPLETE
from campaign.service.transport import SerialTransport
from solver.inputs.errors import InputError
from test_scheduler import ShuffledTransport, campaign, run_campaign


def fake(chain_id, best, done=False, current=None):
    return SimpleNamespace(chain_id=chain_id, best_objective=best, done=done,
                           current_objective=best if current is None else current)


def test_a_chain_that_migrated_stands_where_it_continues_from():
    # Chain 2 migrated before: its own best is 9 but it continues from 1.5 (its current
    # objective); it is the group's best now, and chain 0 (best 5) migrates to it.
    p = Portfolio(every=10, replace=1)
    (m,) = p.decide(20, [fake(0, 5.0), fake(1, 2.0), fake(2, 9.0, current=1.5)])
    assert (m.chain_id, m.donor, m.objective) == (0, 2, 1.5)


def test_worst_chains_migrate_to_the_best_of_their_group():
    p = Portfolio(every=10, replace=1)
    (m,) = p.decide(10, [fake(0, 5.0), fake(1, 2.0), fake(2, 9.0)])
    assert (m.chain_id, m.donor, m.checkpoint, m.objective) == (2, 1, 10, 2.0)
    two = Portfolio(every=10, replace=2).decide(10, [fake(0, 5.0), fake(1, 2.0), fake(2, 9.0)])
    assert [(m.chain_id, m.donor) for m in two] == [(2, 1), (0, 1)]  # never the donor itself


def test_ties_nothing_scored_gaps_and_done_chains():
    p = Portfolio(every=10)
    assert p.decide(10, [fake(0, math.inf), fake(1, math.inf)]) == []  # no donor yet
    assert [m.donor for m in p.decide(10, [fake(3, 1.0), fake(1, 1.0), fake(2, 4.0)])] == [1]  # id breaks ties
    assert p.decide(10, [fake(0, 1.0), fake(1, 1.0)]) == []  # equal is not worse
    assert Portfolio(every=10, min_gap=0.5).decide(10, [fake(0, 1.0), fake(1, 1.4)]) == []
    assert p.decide(10, [fake(0, 1.0), fake(1, 3.0, done=True)]) == []
    assert p.decide(10, [fake(0, 1.0)]) == []  # a group of one has nobody to learn from
    assert p.next_checkpoint(0) == 10 and p.next_checkpoint(10) == 20 and p.next_checkpoint(15) == 20


def test_config_validation_names_the_field():
    assert Portfolio.from_mapping(None) is None and Portfolio.from_mapping(False) is None
    for data, field in (({}, "portfolio.every"), ({"every": 0}, "portfolio.every"),
                        ({"every": 5, "replace": 0}, "portfolio.replace"), ({"every": 5, "keep": 1}, "portfolio.keep"),
                        ({"every": 5, "min_gap": -1}, "portfolio.min_gap")):
        with pytest.raises(InputError) as info:
            Portfolio.from_mapping(data)
        assert info.value.field == field


def test_campaign_with_a_portfolio_is_the_same_for_any_worker_count(tmp_path):
    config = campaign(tmp_path, chains={"replicas": 3}, stopping={"steps": 40},
                      portfolio={"every": 10, "replace": 1})
    ev = SyntheticEvaluator()
    outcome, serial, _ = run_campaign(config, SerialTransport(ev, None))
    assert outcome == COMPLETE
    state = serial.read()
    reference = digest(state)
    migrations = {rec.chain_id: np.asarray(rec.state["migrations"]).tolist() for rec in state.chains}
    assert any(migrations.values())  # the policy did act
    for rec in state.chains:
        assert rec.steps == 40 and rec.state["portfolio_checkpoint"] == 30
        for checkpoint, donor in migrations[rec.chain_id]:
            assert checkpoint in (10, 20, 30)
            donor_rec = next(r for r in state.chains if r.chain_id == donor)
            assert (donor_rec.scene, donor_rec.target) == (rec.scene, rec.target)
    for n, seed in ((2, 1), (5, 2)):
        outcome, store, _ = run_campaign(config, ShuffledTransport(ev, n, seed))
        assert outcome == COMPLETE and digest(store.read()) == reference, f"{n} workers"
    plain = campaign(tmp_path, chains={"replicas": 3}, stopping={"steps": 40})
    assert plain.physics_sha256() != config.physics_sha256()


def test_a_migrated_chain_continues_from_the_donors_best(tmp_path):
    from campaign.service.scheduler import build_drivers
    from campaign.service.store import new_state

    config = campaign(tmp_path, chains={"replicas": 3}, stopping={"steps": 40}, portfolio={"every": 10})
    state = new_state(config)
    drivers = build_drivers(config, state)
    chains = [d.chain for d in drivers]
    assert all(c.hold == 10 for c in chains)
    ev = SyntheticEvaluator()
    group = [c for c, rec in zip(chains, state.chains) if rec.target == 0]
    for chain in group:  # run each chain alone up to the checkpoint: it stops proposing there
        while True:
            cands = chain.propose(4)
            if not cands:
                break
            for cand in cands:
                from campaign.service.evaluator import Task

                task = Task(0, chain.chain_id, cand.step, cand.design.masks, cand.design.load, 0, 0,
                            parent=cand.parent)
                chain.tell([ev(task, None)])
        assert chain.step == 10
    before = {c.chain_id: (c.best_objective, c.best_design) for c in group}
    applied = drivers[0].portfolio.advance()
    assert applied and all(c.hold == 20 for c in group)
    for m in applied:
        chain = next(c for c in group if c.chain_id == m.chain_id)
        assert chain.current_objective == before[m.donor][0]
        np.testing.assert_array_equal(chain.current_design.masks, before[m.donor][1].masks)
        assert chain.best_objective == before[m.chain_id][0]  # its own best is kept


def test_a_longer_budget_continues_the_shorter_campaign_exactly(tmp_path):
    """A chain's first n steps do not depend on its budget, migrations included: the
    600-step main job continues the 300-step one (docs/synthesis.md section 10.3)."""
    ev = SyntheticEvaluator()
    states = {}
    for steps in (20, 40):
        (tmp_path / str(steps)).mkdir()
        config = campaign(tmp_path / str(steps), chains={"replicas": 3}, stopping={"steps": steps},
                          portfolio={"every": 10, "replace": 1})
        outcome, store, _ = run_campaign(config, ShuffledTransport(ev, 3, steps))
        assert outcome == COMPLETE
        states[steps] = {rec.chain_id: rec for rec in store.read().chains}
    assert any(np.asarray(rec.state["migrations"]).size for rec in states[40].values())
    for chain_id, short in states[20].items():
        long = states[40][chain_id]
        assert len(short.history["step"]) == 20 and len(long.history["step"]) == 40
        for key, values in short.history.items():
            if key in NONDETERMINISTIC_HISTORY:
                continue
            a, b = np.asarray(values), np.asarray(long.history[key])[:20]
            same = np.array_equal(a, b, equal_nan=True) if a.dtype.kind == "f" else np.array_equal(a, b)
            assert same, f"chain {chain_id}: {key} differs in the first 20 steps"
