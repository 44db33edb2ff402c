"""The target suite: what is drawn is what its parameters say, the halves, planted targets."""

import math
import os

import numpy as np
import pytest
import yaml

from campaign.search.path_error import KINK_STRETCH, path_error, target_kinks
from campaign.search.targets import TargetPath
from campaign.studies import target_suite as suite

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SUITE = os.path.join(ROOT, "configs", "targets", "suite")


def _length(p):
    return float(np.sum(np.hypot(*np.diff(p, axis=0).T)))


def test_drawn_targets_have_the_kinks_their_parameters_name():
    # Found again by the path error's own kink rule, not from the parameters: every drawn
    # kink is one kink at its place, arcs are no kinks, lengths and directions as drawn.
    for t in suite.analytic_targets(11):
        found = target_kinks(t.points)
        assert len(found) == len(t.params["kinks"]), t.name
        for k, (u, turn) in zip(found, t.params["kinks"]):
            assert k.fraction == pytest.approx(u, abs=0.02), t.name
            # An arc leg adds the turn of its vertices within half a stretch of the corner
            # (and the half steps at the corner itself): at most its turn per length fraction
            # times half a stretch plus one vertex spacing, on each side.
            slack = 0.0
            if t.family == "arc_legs":
                reach = 0.5 * KINK_STRETCH + suite.ARC_SPACING
                slack = abs(t.params["arcs"][0]) * reach / u + abs(t.params["arcs"][1]) * reach / (1 - u)
            assert abs(k.turn - turn) <= slack + 1e-6, t.name
        assert _length(t.points) == pytest.approx(t.params["length"], rel=1e-9)
        assert suite.LENGTH[0] <= t.params["length"] <= suite.LENGTH[1]
        d = t.points[1] - t.points[0]
        start = math.degrees(math.atan2(d[1], d[0]))
        expected = t.params["direction"] + (0.5 * t.params["arcs"][0] / math.ceil(t.params["kinks"][0][0] / suite.ARC_SPACING)
                                            if t.family == "arc_legs" else 0.0)
        assert (start - expected + 180) % 360 - 180 == pytest.approx(0, abs=1e-6), t.name
        for u, turn in t.params["kinks"]:
            assert 30 <= abs(turn) <= 90 and 0.25 <= u <= 0.75


def test_draws_are_seeded_and_directions_cover_the_circle():
    a, b, c = suite.analytic_targets(5), suite.analytic_targets(5), suite.analytic_targets(6)
    assert all(np.array_equal(x.points, y.points) for x, y in zip(a, b))
    assert not all(np.array_equal(x.points, y.points) for x, y in zip(a, c))
    directions = np.array([t.params["direction"] for t in suite.analytic_targets(5)])
    assert np.histogram(directions, bins=4, range=(0, 360))[0].min() >= 2  # every quadrant


def test_split_puts_every_family_of_every_scene_in_both_halves():
    targets = suite.split(suite.analytic_targets(3), 3)
    for scene in suite.SCENES:
        for family, count in suite.FAMILIES.items():
            halves = [t.half for t in targets if t.scene == scene and t.family == family]
            assert len(halves) == count
            assert abs(halves.count("tuning") - halves.count("held_out")) <= 1
            assert "held_out" in halves and "tuning" in halves


def _corner_path(turn_deg=60.0, late_bend_deg=0.0):
    """Levels of a port that moves 2 mm straight, turns at level 10 and (optionally) bends
    again at 90 % of its length (0.1 mm steps)."""
    h = [0.0] * 10 + [turn_deg] * 8 + [turn_deg + late_bend_deg] * 2
    p = [np.zeros(2)]
    for heading in h:
        p.append(p[-1] + 0.2 * np.array([math.cos(math.radians(heading)), math.sin(math.radians(heading))]))
    return np.array(p) + [5.0, 7.0], np.linspace(0.0, 1.0, len(p))


def test_planted_target_is_the_traced_path_that_turns_at_a_contact():
    traced, factors = _corner_path()
    t = suite.planted_target("paper2016", 0, traced, factors, [10], "a file")
    assert t is not None and t.params["turn"] == pytest.approx(60)
    assert np.allclose(t.points, traced - traced[0]) and t.params["load_fraction"] == pytest.approx(1.0)
    # The design itself meets the whole bar against its own planted target.
    assert path_error(traced, t.points, onset_levels=[10]).meets()["all"]
    # No onset at the turn, or an onset where the path does not turn: not planted.
    assert suite.planted_target("paper2016", 0, traced, factors, [], "a file") is None
    assert suite.planted_target("paper2016", 0, traced, factors, [3], "a file") is None
    # Too short.
    assert suite.planted_target("paper2016", 0, (traced - traced[0]) * 0.3, factors, [10], "a file") is None


def test_planted_target_stops_before_a_bend_no_contact_causes():
    traced, factors = _corner_path(late_bend_deg=20.0)  # the bend at level 18 of 20
    t = suite.planted_target("paper2016", 0, traced, factors, [10], "a file")
    assert t is not None and len(target_kinks(t.points)) == 1
    # Cut KINK_STRETCH before the bend, at a level: the prefix ends at level 16 or 17.
    assert t.params["levels"] in (17, 18) and t.params["load_fraction"] == pytest.approx(factors[t.params["levels"] - 1])
    assert np.allclose(t.points, traced[:t.params["levels"]] - traced[0])


def test_shipped_suite_files_are_the_generators_and_load_as_targets():
    index = yaml.safe_load(open(os.path.join(SUITE, "index.yaml")))
    rows = {r["name"]: r for r in index["targets"]}
    drawn = {t.name: t for t in suite.split(suite.analytic_targets(index["seed"]), index["seed"])}
    assert set(drawn) <= set(rows)
    for name, row in rows.items():
        data = yaml.safe_load(open(os.path.join(SUITE, row["file"])))
        target = TargetPath.from_mapping(data, row["file"])
        assert os.path.exists(os.path.join(ROOT, "configs", "scenes", f"{row['scene']}.yaml"))
        if row["family"] == "planted":
            assert os.path.exists(os.path.join(SUITE, row["scene"], f"{name}-design.yaml"))
            continue
        assert row["half"] == drawn[name].half
        assert np.allclose(target.points, drawn[name].points, atol=2e-6)
    for half in suite.HALVES:
        assert {r["scene"] for r in rows.values() if r["half"] == half} == set(suite.SCENES)
        assert any(r["family"] == "planted" and r["half"] == half for r in rows.values())
