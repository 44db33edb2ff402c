"""The campaign mix: replaying a store's chains gives back the designs they evaluated."""

import json

import numpy as np
import pytest

from campaign.cli import run as cli_run
from campaign.cli.bench import main as bench_main, store_histories
from campaign.service.evaluator import SyntheticEvaluator, Task
from campaign.studies.campaign_mix import Mix, replay, summarize, summarize_self_contact
from test_campaign_cli import write_config


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mix")
    cfg, out = write_config(tmp, steps=25)
    assert cli_run.main([cfg, "--serial"]) == 0
    return out


def test_replayed_candidates_reproduce_the_recorded_objectives(store):
    config, histories = store_histories(store)
    mix = replay(config, histories)
    assert len(mix.designs) == sum(len(h["status"]) for h in histories)
    evaluator = SyntheticEvaluator(cost_s=0.0)
    by_chain = {i: h for i, h in enumerate(histories)}
    for d in mix.designs:
        task = Task(0, d.chain, d.step, d.design.masks, d.design.load, d.scene, config.chain_specs()[d.chain].target)
        ev = evaluator(task, None)
        # The synthetic objective is a function of the design only: the same objective
        # means the same candidate as the one the campaign evaluated.
        assert ev.objective == pytest.approx(by_chain[d.chain]["objective"][d.step], rel=0, abs=0)


def test_replay_follows_the_portfolio_migrations_and_the_analysis_overrides(tmp_path):
    cfg, out = write_config(tmp_path, name="p", steps=30, replicas=3, portfolio={"every": 10, "replace": 1},
                            evaluation={"rest_overlap": "drop"})
    assert cli_run.main([cfg, "--serial"]) == 0
    config, histories = store_histories(out)
    assert sum(len(h["migrations"]) for h in histories) > 0  # else this test shows nothing
    mix = replay(config, histories)  # checks itself against every accepted design
    evaluator = SyntheticEvaluator(cost_s=0.0)
    for d in mix.designs:
        task = Task(0, d.chain, d.step, d.design.masks, d.design.load, d.scene, config.chain_specs()[d.chain].target)
        assert evaluator(task, None).objective == pytest.approx(histories[d.chain]["objective"][d.step], rel=0, abs=0)
    mix.save(tmp_path / "mix.json")
    assert Mix.load(tmp_path / "mix.json").scene_objects()[0].contact.rest_overlap == "drop"  # as the campaign
    without = [dict(h, migrations=[]) for h in histories]
    with pytest.raises(ValueError, match="differs"):
        replay(config, without)


def test_a_store_that_does_not_match_the_chain_is_refused(store):
    config, histories = store_histories(store)
    step, masks, load = histories[0]["accepted"][-1]
    histories[0]["accepted"][-1] = (step, np.asarray(masks) + 1e-9, load)
    with pytest.raises(ValueError, match="differs"):
        replay(config, histories)


def test_mix_file_round_trip_and_sample(store, tmp_path):
    mix = replay(*store_histories(store))
    path = tmp_path / "mix.json"
    mix.subset(7).save(path)
    back = Mix.load(path)
    assert len(back.designs) == 7
    picked = mix.subset(7).designs
    for a, b in zip(picked, back.designs):
        assert np.array_equal(a.design.masks, b.design.masks) and a.design.load == b.design.load


def test_bench_from_store_reports_the_mix(store, tmp_path, capsys):
    out = tmp_path / "mix.json"
    assert bench_main(["--from-store", store, "--sample", "4", "--save-mix", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)["mix"]
    assert report["designs"] == 4
    assert sum(s["n"] for s in report["by_status"].values()) == 4
    assert report["paper_chain_hours"] == pytest.approx(40_000 * report["total_s"] / 4 / 3600)
    assert Mix.load(out).designs


def test_bench_mix_bad_input_exits_2(tmp_path, capsys):
    assert bench_main(["--from-store", str(tmp_path / "missing.h5")]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "other"}')
    assert bench_main(["--mix", str(bad)]) == 2
    assert "--from-store" in capsys.readouterr().err


def test_summary_shares_and_ratio():
    rows = [{"status": s, "cpu_s": t, "phases": {"total": t}, "newton_iterations": 1, "factorizations": 1,
             "work": {}} for s, t in (("converged", 1.0), ("converged", 3.0), ("not_converged", 4.0),
                                      ("infeasible", 2.0))]
    rows[0].update(twin_cpu_s=0.5, twin_status="converged")
    s = summarize(rows)
    assert s["failed_share"] == pytest.approx(0.4)
    assert s["by_status"]["converged"]["median_s"] == pytest.approx(2.0)
    assert s["contact_to_free_ratio_median"] == pytest.approx(2.0)
    assert s["evaluations_per_cpu_s"] == pytest.approx(0.4)


def test_bench_mix_times_self_contact_auto_against_off(store, capsys):
    assert bench_main(["--from-store", store, "--sample", "3", "--self-contact", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)["self_contact"]
    assert report["designs"] == 3
    assert report["auto"]["n"] == report["off"]["n"] == report["fe_designs"] <= 3
    if report["fe_designs"]:
        assert report["median_ratio"] == pytest.approx(report["auto"]["median_s"] / report["off"]["median_s"])


def test_self_contact_summary_takes_the_designs_with_fe_work():
    def row(auto, off, status="converged"):
        return {"auto": {"status": status, "cpu_s": auto}, "off": {"status": status, "cpu_s": off},
                "built": True, "touches": auto > 2 * off, "crosses_off": auto > 2 * off}

    rows = [row(1.0, 1.0), row(3.0, 1.0), row(2.0, 2.0), row(0.001, 0.001, "infeasible")]
    s = summarize_self_contact(rows)
    assert s["fe_designs"] == 3 and s["designs"] == 4
    assert s["auto"]["median_s"] == pytest.approx(2.0) and s["off"]["median_s"] == pytest.approx(1.0)
    assert s["median_ratio"] == pytest.approx(2.0)
    assert s["per_design_ratio_median"] == pytest.approx(1.0)
    assert s["touching"] == 1 and s["crossing_off"] == 1


def test_analysed_designs_by_recorded_status():
    from campaign.studies.campaign_mix import FAILED, Mix, MixDesign
    from solver.inputs.design import Design

    statuses = ["converged", "infeasible", "not_converged", "converged", "contact_chattering", "converged"]
    designs = [MixDesign(0, i, 0, Design(np.zeros((0, 5)), 1.0), s) for i, s in enumerate(statuses)]
    mix = Mix([], designs)
    assert [d.step for d in mix.analysed()] == [0, 2, 3, 4, 5]
    assert [d.step for d in mix.analysed(failed=True)] == [2, 4]
    assert all(d.status in FAILED for d in mix.analysed(failed=True))
    assert [d.step for d in mix.analysed(converged_every=2)] == [0, 5]
