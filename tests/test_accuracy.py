"""Accuracy-cost study: metrics, front, presets, docs block, and the command end to end."""

import json
import math
import os

import numpy as np
import pytest

from solver import Scene

from campaign.studies import accuracy
from campaign.studies.accuracy import (PRESETS, Run, Setting, choose_presets, curve_distance, kendall_tau,
                                       level_error, pair_agreement, pareto_front, write_doc_section)
from campaign.cli.accuracy import main as accuracy_main

from helpers import config_path


def test_level_error_is_relative_and_interpolates_the_reference():
    factors = np.linspace(0.0, 1.0, 5)
    ref_factors = np.linspace(0.0, 1.0, 9)
    ref = np.column_stack([ref_factors, ref_factors**2]) + [3.0, 4.0]  # a parabola, offset
    same = np.column_stack([factors, factors**2]) - [1.0, 1.0]  # same shape, another start
    err = level_error(same, factors, ref, ref_factors)
    # Linear interpolation of the reference between its points is the only difference.
    assert err < 0.25 * (1.0 / 8) ** 2
    moved = same + np.outer(factors, [0.0, 0.1])
    length = np.sum(np.linalg.norm(np.diff(ref, axis=0), axis=1))
    assert level_error(moved, factors, ref, ref_factors) == pytest.approx(0.1 / length, rel=0.02)
    assert level_error(10 * moved, factors, 10 * ref, ref_factors) == pytest.approx(
        level_error(moved, factors, ref, ref_factors))


def _arc(count, radius=7.0):
    """Points of a quarter circle of ``radius`` (mm) at ``count`` equal angles, and the angles' load factors."""
    t = np.linspace(0.0, 1.0, count)
    angle = 0.5 * np.pi * t
    return radius * np.column_stack([np.sin(angle), 1.0 - np.cos(angle)]), t


def test_curve_distance_sees_a_turn_between_levels_that_the_level_error_misses():
    radius = 7.0
    fine, fine_t = _arc(41, radius)
    coarse, coarse_t = _arc(6, radius)  # the same curve, at 5 of the fine levels
    assert level_error(coarse, coarse_t, fine, fine_t) < 1e-12
    # The fine polyline's vertex halfway along a coarse chord lies R (1 - cos(pi/20)) off the chord.
    length = 40 * 2.0 * radius * np.sin(np.pi / 160)
    hausdorff, mean = curve_distance(coarse, fine)
    assert hausdorff == pytest.approx(radius * (1.0 - np.cos(np.pi / 20)) / length, rel=1e-9)
    assert 0.0 < mean < hausdorff
    assert max(curve_distance(fine + [3.0, -2.0], fine)) < 1e-12  # only the displacement path counts
    assert curve_distance(fine[::-1] - fine[-1] + fine[0], fine)[0] > 0.5  # the same curve backwards is another


def _bent_strip(load_steps, turn_tol=0.0):
    """The clamped strip under a dead tip load at 135 deg of PL^2/EI = 10: the tip path turns by far
    more between 5 nominal levels than between 40 (``turn_tol`` 0: plain nominal steps)."""
    from solver import Design, analyze

    from helpers import cantilever_scene

    phi = np.radians(135.0)
    scene, length, height = cantilever_scene(20, 2, load_steps=load_steps, fidelity={"turn_tol": turn_tol},
                                             input_direction=(np.cos(phi), np.sin(phi)))
    ei = scene.E / (1.0 - scene.nu**2) * scene.thickness * height**3 / 12.0
    result = analyze(scene, Design(np.zeros((0, 5)), 10.0 * ei / length**2))
    assert result.ok
    return result


def _outcome(result):
    return {"status": result.status.value, "path": result.path, "load_factors": result.load_factors,
            "volume_fraction": 0.3, "seconds": 0.0, "newton_iterations": 0, "touched": False}


def test_the_study_sees_the_turn_a_5_step_polyline_misses():
    from campaign.search.targets import TargetPath

    coarse, fine = _bent_strip(5), _bent_strip(40)
    assert list(coarse.load_factors) == pytest.approx(np.arange(6) / 5)
    # At the 5 levels both analyses agree (to the Newton tolerance): the old metric sees nothing.
    assert level_error(coarse.path, coarse.load_factors, fine.path, fine.load_factors) < 1e-5
    # Between them the fine path bends away from the coarse chords (distance to the chord of
    # each fine point's own coarse increment, written out here).
    u, v = coarse.path - coarse.path[0], fine.path - fine.path[0]
    off = []
    for lam, p in zip(fine.load_factors, v):
        k = min(int(lam * 5), 4)
        a, b = u[k], u[k + 1]
        t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        off.append(np.linalg.norm(a + t * (b - a) - p))
    length = np.sum(np.linalg.norm(np.diff(v, axis=0), axis=1))
    assert max(off) / length > 0.01
    targets = [TargetPath.from_yaml(config_path("targets", name)) for name in
               ("kink1_mid_45.yaml", "kink1_early_shallow.yaml", "kink2_hook.yaml")]
    reference = Run(Setting("reference", "40 steps"), [_outcome(fine)])
    row = accuracy.summarise(Run(Setting("load_steps", "n5"), [_outcome(coarse)]), reference, targets, [])
    assert row["level_error_max"] < 1e-5
    assert row["path_error_max"] >= max(off) / length * (1.0 - 1e-9)
    assert row["shape_error_max"] > 0.05  # the shape terms, the heart of the objective, move
    assert row["designer_error_max"] > 0.0
    # With the default turn control the same 5 nominal steps follow the turn.
    resolved = accuracy.summarise(Run(Setting("turn", "n5 turn 5"), [_outcome(_bent_strip(5, 5.0))]), reference,
                                  targets, [])
    assert resolved["path_error_max"] < 0.25 * row["path_error_max"]
    assert resolved["shape_error_max"] < 0.25 * row["shape_error_max"]


def test_ranking_metrics():
    ref = np.array([1.0, 2.0, 3.0, 4.0, np.inf])
    assert kendall_tau(ref, ref) == pytest.approx(1.0)
    assert kendall_tau(-ref[:4], ref[:4]) == pytest.approx(-1.0)
    swapped = np.array([2.0, 1.0, 3.0, 4.0, np.inf])
    assert 0.0 < kendall_tau(swapped, ref) < 1.0
    pairs = [(0, 1), (2, 3), (3, 4)]
    assert pair_agreement(ref, ref, pairs) == 1.0
    assert pair_agreement(swapped, ref, pairs) == pytest.approx(2 / 3)
    failed = np.array([1.0, 2.0, 3.0, np.inf, np.inf])  # a failure ranks last
    assert pair_agreement(failed, ref, pairs) == pytest.approx(2 / 3)  # (3, 4) can no longer be told apart
    assert math.isnan(pair_agreement(ref, ref, []))


def _row(group, label, t, err, failures=0, tau=1.0, pairs=1.0, fidelity=None):
    return {"group": group, "label": label, "median_s": t, "path_error_p90": err, "failures": failures,
            "objective_error_median": err / 10.0, "shape_error_p90": err,
            "kendall_tau": tau, "pair_agreement": pairs, "changes": {"fidelity": fidelity or {}}}


def test_front_and_presets_follow_the_rules():
    rows = [
        _row("reference", "reference", 1.0, 0.0),
        _row("quadrature", "q1", 0.01, 0.2, tau=0.7, pairs=0.8),
        _row("quadrature", "q3", 0.02, 0.03, tau=0.9, pairs=0.95),
        _row("grid", "q6", 0.05, 0.005, tau=0.99, pairs=0.99),
        _row("grid", "slow and bad", 0.2, 0.05),
        _row("grid", "q12", 0.1, 0.0005),
        _row("grid", "fails", 0.001, 0.0, failures=1),
        _row("smoothing", "passes 0", 0.001, 0.0),
    ]
    front = [r["label"] for r in pareto_front(rows)]
    assert front == ["q1", "q3", "q6", "q12"]
    chosen = choose_presets(rows)
    assert {k: v["label"] for k, v in chosen.items()} == {"draft": "q3", "standard": "q6", "paper": "q12"}
    # Within the timing resolution the more accurate setting wins.
    close = rows + [_row("grid", "q6 finer", 0.055, 0.001, tau=0.99, pairs=0.99)]
    assert choose_presets(close)["standard"]["label"] == "q6 finer"
    assert choose_presets(close, resolution=0.05)["standard"]["label"] == "q6"
    # A row that also changes contact settings is not a fidelity section: never a preset.
    contact = dict(_row("contact", "pen.tol", 0.05, 0.0001, tau=0.99, pairs=0.99),
                   changes={"contact": {"penetration_tol": 1e-4}})
    assert choose_presets(rows + [contact])["standard"]["label"] == "q6"
    # Equally accurate and within the timing resolution: the preset's current fidelity stays.
    current = _row("turn", "current", 0.052, 0.005, tau=0.99, pairs=0.99, fidelity=PRESETS["standard"])
    assert choose_presets(rows + [current])["standard"]["label"] == "current"
    worse = dict(current, path_error_p90=0.0051)
    assert choose_presets(rows + [worse])["standard"]["label"] == "q6"
    assert choose_presets(rows, {"impossible": {"path_error_p90": 0.0, "objective_error_median": 0.0,
                                                "shape_error_p90": 0.0,
                                                "kendall_tau": 1.0, "pair_agreement": 1.0}})["impossible"] is None


def test_presets_are_valid_fidelity_sections():
    base = Scene.from_yaml(config_path("scenes", "small.yaml"))
    assert set(PRESETS) == {"draft", "standard", "paper"}
    assert accuracy.DEFAULT_PRESET in PRESETS
    for name in PRESETS:
        scene = Scene.from_mapping({
            "domain": {"cells_x": 4, "cells_y": 4},
            "supports": [{"box": [-0.1, -0.3, 1.0, 1.0]}],
            "input": {"point": [3.0, 0.0]}, "output": {"point": [3.0, 5.0]},
            "fidelity": accuracy.preset(name),
        })
        assert scene.fidelity.quadrature == PRESETS[name]["quadrature"]
        assert accuracy.with_preset(base, name).fidelity.load_steps == PRESETS[name]["load_steps"]
    with pytest.raises(KeyError):
        accuracy.preset("best")


def test_doc_section_replaces_only_its_block(tmp_path):
    page = tmp_path / "page.md"
    write_doc_section(str(page), "a", "first")
    page.write_text("# Title\n\n" + page.read_text() + "\nafter\n")
    write_doc_section(str(page), "b", "other")
    write_doc_section(str(page), "a", "second\n")
    text = page.read_text()
    assert text.startswith("# Title\n\n<!-- BEGIN generated:a -->\nsecond\n<!-- END generated:a -->")
    assert "first" not in text and "\nafter\n" in text and "other" in text
    assert text.count("BEGIN generated:a") == 1


def test_summarise_counts_failures_and_is_exact_against_itself(small_scene):
    outcome = {"status": "converged", "path": np.array([[0.0, 0.0], [0.5, 0.1], [1.0, 0.5]]),
               "load_factors": np.array([0.0, 0.5, 1.0]), "volume_fraction": 0.4, "seconds": 0.1,
               "newton_iterations": 3, "touched": False}
    failed = dict(outcome, status="not_converged")
    from campaign.search.targets import TargetPath

    target = TargetPath.from_yaml(config_path("targets", "kink1_mid_45.yaml"))
    reference = Run(Setting("reference", "reference"), [outcome, outcome])
    row = accuracy.summarise(reference, reference, [target], [(0, 1)])
    assert row["failures"] == 0 and row["path_error_max"] < 1e-12 and row["objective_error_median"] == 0.0
    bad = accuracy.summarise(Run(Setting("x", "y"), [outcome, failed]), reference, [target], [(0, 1)])
    assert bad["failures"] == 1


def test_accuracy_command_end_to_end(tmp_path, capsys):
    docs = tmp_path / "accuracy.md"
    code = accuracy_main([config_path("scenes", "small.yaml"), "--quick", "--mesh", "none", "--parents", "1,0,1",
                          "--json", "--quiet", "--figures", str(tmp_path / "fig"), "--docs", str(docs),
                          "--robustness", "30", "--save", str(tmp_path / "saved.json")])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    saved = json.loads((tmp_path / "saved.json").read_text())
    assert saved["rows"] == report["rows"] and saved["robustness"] == report["robustness"]
    assert len(report["designs"]) >= 3 and report["contact_designs"]
    assert report["robustness"]["designs"] > 0 and set(report["robustness"]["tried"]) == set(PRESETS)
    assert [r["group"] for r in report["rows"]][0] == "reference"
    reference = report["rows"][0]
    assert reference["path_error_max"] < 1e-12 and reference["kendall_tau"] == pytest.approx(1.0)
    assert (tmp_path / "fig" / "accuracy_pareto.png").stat().st_size > 10_000
    text = docs.read_text()
    assert "### Presets" in text and "![accuracy_pareto](fig/accuracy_pareto.png)" in text


def test_robustness_stops_a_candidate_at_its_first_failure_and_tries_the_next(monkeypatch):
    """Each candidate is analysed design by design until one fails; the first that
    converges on all becomes the preset."""
    import solver
    from types import SimpleNamespace

    calls = []
    fails = {("draft", 1), ("draft", 2), ("standard", 0)}  # (quadrature label, design index)

    def fake_analyze(scene, design, deadline=None):
        calls.append((scene.fidelity.quadrature, design))
        bad = (_LABELS[scene.fidelity.quadrature], design) in fails
        return SimpleNamespace(ok=not bad, status=SimpleNamespace(value="not_converged" if bad else "converged"),
                               reason="stalled" if bad else "")

    _LABELS = {1: "draft", 3: "draft", 6: "standard", 12: "standard", 25: "paper"}
    monkeypatch.setattr(solver, "analyze", fake_analyze)
    rows = [{"group": "grid", "label": f"q{q}", "failures": 0, "changes": {"fidelity": {"quadrature": q}}}
            for q in (1, 3, 6, 12, 25)]
    candidates = {"draft": [rows[0], rows[1]], "standard": [rows[2], rows[3]], "paper": [rows[4]]}
    monkeypatch.setattr(accuracy, "preset_candidates", lambda rows, rules=None, base=None: candidates)
    monkeypatch.setattr(accuracy, "_preset_entry", lambda report, row: row["label"])
    samples = [SimpleNamespace(label=f"d{i}", design=i) for i in range(4)]
    base = Scene.from_yaml(config_path("scenes", "small.yaml"))
    report = accuracy.robust_presets({"rows": rows, "presets": {}, "base_fidelity": {}}, base, samples)
    tried = report["robustness"]["tried"]
    # q1 and q3 are both "draft" quadratures here: q1 fails on design 1 after 2 analyses, q3 likewise.
    assert [(t["label"], t["failures"], t["checked"]) for t in tried["draft"]] == [
        ("grid: q1", ["d1"], 2), ("grid: q3", ["d1"], 2)]
    assert report["presets"]["draft"] is None
    assert [(t["failures"], t["checked"]) for t in tried["standard"]] == [(["d0"], 1), (["d0"], 1)]
    assert tried["paper"] == [{"label": "grid: q25", "failures": [], "checked": 4, "why": ""}]
    assert report["presets"]["paper"] == "q25"
    assert len(calls) == 2 + 2 + 1 + 1 + 4
    assert "not_converged: stalled" in tried["draft"][0]["why"]


@pytest.mark.parametrize("args", [["--parents", "1,2"], ["--parents", "0,0,0"], ["--mesh", "2,1"],
                                  ["--mesh", "x"], ["--targets", "/nonexistent"],
                                  ["--groups", "turn,bogus"], ["--groups", ""], ["--save", "/nonexistent/r.json"]])
def test_accuracy_refuses_bad_options(args, capsys):
    assert accuracy_main([config_path("scenes", "small.yaml"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err


def test_the_saved_study_picks_the_presets_the_solver_ships():
    """docs/figures/accuracy.json (the measured study behind docs/accuracy.md), judged by
    the current rules and its own robustness record, picks exactly ``solver.inputs.presets``."""
    from campaign.cli.args import PROJECT_ROOT

    with open(os.path.join(PROJECT_ROOT, "docs", "figures", "accuracy.json"), encoding="utf-8") as fh:
        report = accuracy.finish_report(json.load(fh))
    assert {name: entry["fidelity"] for name, entry in report["presets"].items()} == PRESETS


def test_the_scene_default_is_the_preset_the_study_justifies():
    from dataclasses import asdict

    from solver.inputs.scene import Fidelity

    assert asdict(Fidelity()) == PRESETS[accuracy.DEFAULT_PRESET]