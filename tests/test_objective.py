"""Fourier-shape-descriptor objective, the scoring rules, and target files."""

import glob
import math
import os
from types import SimpleNamespace

import numpy as np
import pytest

from campaign.search.objective import (
    ObjectiveTerms,
    ObjectiveWeights,
    objective_terms,
    resample_by_arc_length,
    score_result,
    shape_descriptors,
    wrap_angle,
)
from campaign.search.targets import TargetPath
from solver.inputs.errors import InputError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TERMS = ("shape_a", "shape_b", "length", "orientation", "volume", "total")


def polyline(start_deg, segments):
    """Open path from the origin: segments = [(length, turn before it in deg), ...]."""
    p, d = [np.zeros(2)], math.radians(start_deg)
    for length, turn in segments:
        d += math.radians(turn)
        p.append(p[-1] + length * np.array([math.cos(d), math.sin(d)]))
    return np.array(p)


def rotate(p, angle):
    c, s = math.cos(angle), math.sin(angle)
    return p @ np.array([[c, s], [-s, c]])


TARGET = polyline(10, [(2.0, 0), (2.0, 60)])  # kink at mid-length, +60 deg
OTHER = polyline(-20, [(1.0, 0), (2.5, -35), (1.0, 50)])  # two kinks, different everything


def terms(path, target=TARGET, vf=0.2, weights=None):
    return objective_terms(path, target, vf, weights).as_dict()


def test_identical_paths_score_zero():
    t = objective_terms(TARGET, TARGET, 0.25)
    assert t.total == 0.0 and all(v == 0.0 for v in t.as_dict().values())
    assert not t.degenerate


def test_translation_invariant():
    base, moved = terms(OTHER), terms(OTHER + [3.7, -12.25])
    assert base["total"] > 0.1
    for k in TERMS:
        assert moved[k] == pytest.approx(base[k], abs=1e-9)


@pytest.mark.parametrize("scale", [0.3, 1.7, 4.0])
def test_scaling_changes_only_the_length_term(scale):
    base, scaled = terms(OTHER), terms(scale * OTHER)
    for k in ("shape_a", "shape_b", "orientation", "volume"):
        assert abs(scaled[k] - base[k]) < 1e-9
    assert abs(scaled["length"] - base["length"]) > 1e-3


@pytest.mark.parametrize("angle", [0.4, -1.3, 2.9])
def test_rotation_changes_only_the_orientation_term(angle):
    base, turned = terms(OTHER), terms(rotate(OTHER, angle))
    for k in ("shape_a", "shape_b", "length", "volume"):
        assert abs(turned[k] - base[k]) < 1e-9
    assert abs(turned["orientation"] - base["orientation"]) > 1e-3


def test_closer_shape_scores_lower():
    close = polyline(10, [(2.0, 0), (2.0, 50)])  # 10 deg less turning
    far = polyline(10, [(0.8, 0), (3.2, 10)])  # early, shallow kink
    tc, tf = objective_terms(close, TARGET, 0.2), objective_terms(far, TARGET, 0.2)
    assert tc.shape_a + tc.shape_b < tf.shape_a + tf.shape_b
    assert tc.total < tf.total


def test_moving_the_kink_changes_the_shape_terms():
    t_early = objective_terms(polyline(10, [(1.0, 0), (3.0, 60)]), TARGET, 0.2)
    t_late = objective_terms(polyline(10, [(3.0, 0), (1.0, 60)]), TARGET, 0.2)
    for t in (t_early, t_late):
        assert t.shape_a + t.shape_b > 1e-2
        assert t.length == pytest.approx(0.0, abs=1e-20)  # same length, same start direction
        assert t.orientation == pytest.approx(0.0, abs=1e-20)


def test_open_path_formula_is_the_exact_integral():
    # phi*(t) = phi(L t / 2pi) + t is a step function plus t: integrate it numerically.
    p = OTHER
    d = shape_descriptors(p, harmonics=5, resample=None)
    seg = np.diff(p, axis=0)
    psi = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    t_edges = 2 * math.pi * np.concatenate([[0], np.cumsum(np.hypot(*seg.T))]) / d.length
    t = np.linspace(0, 2 * math.pi, 400_001)
    phi = psi[np.clip(np.searchsorted(t_edges, t, side="right") - 1, 0, len(psi) - 1)] - psi[0]
    for n in range(1, 6):
        a = np.trapezoid((phi + t) * np.cos(n * t), t) / math.pi
        b = np.trapezoid((phi + t) * np.sin(n * t), t) / math.pi
        assert d.a[n - 1] == pytest.approx(a, abs=2e-4)
        assert d.b[n - 1] == pytest.approx(b, abs=2e-4)
    # The paper's Eq. 9 differs by exactly the net-turning term -(Phi + 2 pi)/(n pi).
    lit = shape_descriptors(p, harmonics=5, resample=None, net_turning=False)
    net = psi[-1] - psi[0]
    n = np.arange(1, 6)
    assert np.allclose(d.b - lit.b, -(net + 2 * math.pi) / (n * math.pi), atol=1e-12)
    assert np.allclose(d.a, lit.a, atol=1e-15)


def test_net_turning_term_makes_a_vanishing_tail_harmless():
    # A 90 deg turn followed by a tail of length eps is geometrically a straight line.
    straight = polyline(0, [(4.0, 0)])
    tail = polyline(0, [(4.0, 0), (1e-6, 90)])
    exact = ObjectiveWeights(resample=None)
    paper = ObjectiveWeights(resample=None, net_turning=False)
    t_exact = objective_terms(tail, straight, 0.2, exact)
    t_paper = objective_terms(tail, straight, 0.2, paper)
    assert t_exact.shape_a + t_exact.shape_b < 1e-6
    assert t_paper.shape_a + t_paper.shape_b > 1.0  # Eq. 9 sees the invisible kink


@pytest.mark.parametrize("count", [16, 64, 257])
def test_resampling_count_is_configurable(count):
    w = ObjectiveWeights(resample=count, harmonics=7)
    d = shape_descriptors(OTHER, w.harmonics, w.resample)
    assert d.a.shape == (7,) and d.b.shape == (7,)
    assert objective_terms(OTHER, OTHER, 0.2, w).total == 0.0
    r = resample_by_arc_length(OTHER, count)
    steps = np.hypot(*np.diff(r, axis=0).T)
    assert r.shape == (count, 2)
    assert np.allclose(r[[0, -1]], OTHER[[0, -1]])
    assert steps.max() <= d.length / (count - 1) + 1e-12  # chords never exceed the arc step


def test_orientation_error_is_wrapped():
    a = polyline(179, [(3.0, 0)])
    b = polyline(-179, [(3.0, 0)])
    t = objective_terms(a, b, 0.2)
    assert t.orientation == pytest.approx(0.1 * math.radians(2) ** 2, rel=1e-9)
    assert wrap_angle(math.pi) == pytest.approx(math.pi) and wrap_angle(-math.pi) == pytest.approx(math.pi)


def test_volume_penalty_only_above_target():
    assert objective_terms(TARGET, TARGET, 0.29).volume == 0.0
    assert objective_terms(TARGET, TARGET, 0.50).volume == pytest.approx(15 * 0.20)


@pytest.mark.parametrize(
    "path",
    [
        np.zeros((5, 2)),  # port did not move
        np.zeros((1, 2)),  # a single point
        np.zeros((0, 2)),  # nothing
        np.array([[1.0, 1.0], [1.0, 1.0 + 1e-13]]),  # round-off motion only
    ],
)
def test_degenerate_paths_give_finite_penalty(path):
    t = objective_terms(path, TARGET, 0.2)
    assert t.degenerate
    assert all(math.isfinite(v) for v in t.as_dict().values())
    assert t.orientation == pytest.approx(0.1 * math.pi**2)
    # never better than a straight move of any length in the target's initial direction
    for length in (0.1, 2.0, 4.0):
        assert t.total >= objective_terms(polyline(10, [(length, 0)]), TARGET, 0.2).total


def test_repeated_points_change_nothing():
    doubled = np.repeat(OTHER, 3, axis=0)
    a, b = terms(OTHER), terms(doubled)
    for k in TERMS:
        assert a[k] == pytest.approx(b[k], abs=1e-12)
        assert math.isfinite(b[k])


def test_exact_reversal_is_finite():
    out_and_back = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 0.0]])
    t = objective_terms(out_and_back, TARGET, 0.2)
    assert math.isfinite(t.total) and not t.degenerate


def test_non_finite_input_is_refused():
    bad = TARGET.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError):
        objective_terms(bad, TARGET, 0.2)
    with pytest.raises(ValueError):
        objective_terms(TARGET, TARGET, float("nan"))


def test_weights_from_mapping():
    w = ObjectiveWeights.from_mapping({"harmonics": 12, "resample": None, "lambda_a": 10})
    assert (w.harmonics, w.resample, w.lambda_a, w.lambda_b) == (12, None, 10.0, 30.0)
    for bad in ({"harmonics": 0}, {"resample": 2}, {"lambda_a": -1}, {"nope": 1}, {"net_turning": "yes"}):
        with pytest.raises(InputError):
            ObjectiveWeights.from_mapping(bad)


def fake_result(status="converged", path=TARGET, factors=None, vf=0.2):
    factors = np.linspace(0, 1, len(path)) if factors is None else factors
    return SimpleNamespace(status=status, reason="", path=path, load_factors=factors, volume_fraction=vf)


def test_score_result_rules():
    status, obj, t = score_result(fake_result(), TARGET)
    assert status == "converged" and obj == 0.0 and isinstance(t, ObjectiveTerms)
    assert score_result(fake_result("not_converged"), TARGET) == ("not_converged", None, None)
    short = fake_result(factors=np.linspace(0, 0.6, len(TARGET)))
    assert score_result(short, TARGET) == ("incomplete_path", None, None)
    nan_path = TARGET.copy()
    nan_path[-1] = np.inf
    assert score_result(fake_result(path=nan_path), TARGET)[0] == "non_finite"
    assert score_result(fake_result(vf=float("nan")), TARGET)[0] == "non_finite"


def test_score_result_accepts_the_solver_status_enum():
    from solver.inputs.result import Status

    assert score_result(fake_result(Status.CONVERGED), TARGET)[0] == "converged"
    assert score_result(fake_result(Status.INFEASIBLE), TARGET)[0] == "infeasible"


def turning_degrees(points):
    seg = np.diff(points, axis=0)
    psi = np.arctan2(seg[:, 1], seg[:, 0])
    return np.degrees(wrap_angle(np.diff(psi)))


def test_target_files():
    files = sorted(glob.glob(os.path.join(ROOT, "configs", "targets", "*.yaml")))
    kinks = []
    for f in files:
        t = TargetPath.from_yaml(f)
        assert np.allclose(t.points[0], 0.0), f
        assert 2.0 <= t.length <= 8.0, f
        assert len(t.note) > 40, f
        kinks.append(int(np.sum(np.abs(turning_degrees(t.points)) > 10)))
        assert objective_terms(t.points, t, 0.3).total == 0.0
    assert kinks.count(1) >= 4 and kinks.count(2) >= 2
    one = [TargetPath.from_yaml(f) for f, k in zip(files, kinks) if k == 1]
    where = {round(float(np.hypot(*np.diff(t.points[:2], axis=0)[0]) / t.length), 2) for t in one}
    angles = {round(float(abs(turning_degrees(t.points)[0]))) for t in one}
    assert len(where) == len(one) and len(angles) == len(one)  # all kink locations and angles differ


@pytest.mark.parametrize(
    "data, field",
    [
        ({"points": [[0, 0]]}, "points"),
        ({"points": [[0, 0], [0, 0]]}, "points"),
        ({"points": [[0, 0], [1, float("nan")]]}, "points[1].y"),
        ({"points": [[0, 0], [1e6, 0]]}, "points[1].x"),
        ({"points": [[0, 0], [1, 0, 2]]}, "points[1]"),
        ({"points": [[0, 0], [2, 0], [1, 0]]}, "points[1]"),
        ({"points": [[0, 0], [1, 0]], "colour": "red"}, "colour"),
        ({"note": "no points"}, "points"),
        ({"points": [[0, 0], [1, True]]}, "points[1].y"),
        ([1, 2], "target"),
    ],
)
def test_invalid_targets_raise_input_error(data, field):
    with pytest.raises(InputError) as err:
        TargetPath.from_mapping(data, source="t.yaml")
    assert err.value.field == field


def test_target_point_cap(tmp_path):
    from campaign.search import targets

    rows = [[float(i) * 1e-3, 0.0] for i in range(targets.MAX_POINTS + 1)]
    with pytest.raises(InputError, match="2 to"):
        TargetPath.from_mapping({"points": rows})
    f = tmp_path / "t.yaml"
    f.write_text("points: [[0, 0], [1, 2]]\nnote: fine\n")
    t = TargetPath.from_yaml(f)
    assert t.name == "t" and t.points.shape == (2, 2) and not t.points.flags.writeable


def _scaled_pair(scale):
    """A kinked target and a traced path that misses it (shorter, bent elsewhere), both scaled."""
    target = np.array([[0.0, 0.0], [1.0, 0.0], [1.0 + 0.6, 0.8]]) * scale
    traced = np.array([[0.0, 0.0], [0.7, 0.1], [1.1, 0.3], [1.4, 0.45]]) * scale
    return target, traced


def test_relative_objective_costs_the_same_relative_error_the_same_at_any_size():
    # Every term relative to the target length: a 2 mm and an 8 mm copy of the same pair of
    # paths score alike. With the paper's length term (mm^2) they do not (16x the length term).
    rel = ObjectiveWeights(lambda_position=30.0, lambda_turning=5.0, relative_length=True)
    small, large = (objective_terms(p, t, 0.3, rel) for t, p in (_scaled_pair(1.0), _scaled_pair(4.0)))
    for key, value in small.as_dict().items():
        assert large.as_dict()[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    paper_small, paper_large = (objective_terms(p, t, 0.3) for t, p in (_scaled_pair(1.0), _scaled_pair(4.0)))
    assert paper_large.length == pytest.approx(16 * paper_small.length)
    # The relative length term is the squared relative length error.
    t, p = _scaled_pair(1.0)
    lengths = [float(np.sum(np.hypot(*np.diff(x, axis=0).T))) for x in (t, p)]
    assert small.length == pytest.approx(((lengths[0] - lengths[1]) / lengths[0]) ** 2)


def test_turning_term_sees_a_missed_kink_in_proportion_to_its_angle():
    # A straight path along the first leg of an L-like target of equal legs turning by phi:
    # the turning functions differ by 0 then phi, RMS phi / sqrt(2) (up to the resampled
    # corner), so a missed 30 deg kink costs a third of a missed 90 deg one.
    w = ObjectiveWeights(lambda_turning=1.0)
    costs = {}
    for phi in (30.0, 90.0):
        a = math.radians(phi)
        target = [[0, 0], [2, 0], [2 + 2 * math.cos(a), 2 * math.sin(a)]]
        terms = objective_terms([[0, 0], [4, 0]], target, 0.3, w)
        costs[phi] = terms.turning
        assert terms.turning == pytest.approx(a / math.sqrt(2), rel=0.03)
        assert "turning" in terms.as_dict() and terms.total == pytest.approx(
            sum(v for k, v in terms.as_dict().items() if k != "total"))
    assert costs[90.0] / costs[30.0] == pytest.approx(3.0, rel=0.03)
    # Unweighted (the paper's objective), the term is absent.
    assert "turning" not in objective_terms([[0, 0], [4, 0]], target, 0.3).as_dict()


def test_turning_and_relative_length_keys_are_validated():
    w = ObjectiveWeights.from_mapping({"preset": "designer", "lambda_turning": 2.5, "relative_length": True})
    assert w.lambda_turning == 2.5 and w.relative_length
    with pytest.raises(InputError, match="objective.relative_length"):
        ObjectiveWeights.from_mapping({"relative_length": "yes"})
    with pytest.raises(InputError, match="objective.lambda_turning"):
        ObjectiveWeights.from_mapping({"lambda_turning": -1})


def _overshooting_path():
    """Levels 0..10 of a port that traces an L target (2 mm along x, then 2 mm up) exactly
    up to level 8 (load fraction 0.8) and then runs on for 1 mm more in the wrong direction."""
    along = [[0.5 * i, 0.0] for i in range(5)]  # levels 0-4: (0,0) .. (2,0)
    up = [[2.0, 0.5 * i] for i in range(1, 5)]  # levels 5-8: .. (2,2)
    off = [[2.0 + 0.5 * i, 2.0] for i in range(1, 3)]  # levels 9-10: wrong way
    return np.array(along + up + off, dtype=float), np.linspace(0.0, 1.0, 11)


def test_best_prefix_scores_the_prefix_that_traces_the_target_and_says_where_it_ends():
    target = [[0, 0], [2, 0], [2, 2]]
    path, factors = _overshooting_path()
    w = ObjectiveWeights(lambda_position=30.0, best_prefix=True)
    status, objective, terms = score_result(fake_result(path=path, factors=factors), target, w)
    # Level 8 is the target itself: objective 0 there, the lowest possible.
    assert status == "converged" and objective == pytest.approx(0.0, abs=1e-9)
    assert terms.load_fraction == pytest.approx(0.8) and terms.levels == 9
    # Without it, the whole path is scored (the overshoot costs), and at full load.
    _, whole, plain = score_result(fake_result(path=path, factors=factors), target,
                                   ObjectiveWeights(lambda_position=30.0))
    assert whole > 1.0 and plain.load_fraction == 1.0 and plain.levels is None


def test_best_prefix_scores_what_a_failed_analysis_traced():
    target = [[0, 0], [2, 0], [2, 2]]
    path, factors = _overshooting_path()
    w = ObjectiveWeights(best_prefix=True)
    # Gave up after level 6 (load fraction 0.6): scored on levels 0-6; the best is all of them.
    status, objective, terms = score_result(fake_result("not_converged", path[:7], factors[:7]), target, w)
    assert status == "converged" and terms.load_fraction == pytest.approx(0.6) and terms.levels == 7
    assert objective == pytest.approx(objective_terms(path[:7], target, 0.2, w).total)
    # Below prefix_min_load, or a status outside the list (a wall-clock timeout): still a rejection.
    assert score_result(fake_result("not_converged", path[:2], factors[:2]), target, w)[0] == "not_converged"
    assert score_result(fake_result("timeout", path[:7], factors[:7]), target, w)[0] == "timeout"


def test_best_prefix_failed_scores_a_converged_analysis_whole_and_rescues_a_failed_one():
    target = [[0, 0], [2, 0], [2, 2]]
    path, factors = _overshooting_path()
    w = ObjectiveWeights(lambda_position=30.0, best_prefix="failed")
    _, whole, terms = score_result(fake_result(path=path, factors=factors), target, w)
    assert terms.load_fraction == 1.0 and whole == pytest.approx(objective_terms(path, target, 0.2, w).total)
    status, _, terms = score_result(fake_result("contact_chattering", path[:7], factors[:7]), target, w)
    assert status == "converged" and terms.load_fraction == pytest.approx(0.6)
    assert ObjectiveWeights.from_mapping({"best_prefix": "failed"}).best_prefix == "failed"
    with pytest.raises(InputError, match="objective.best_prefix"):
        ObjectiveWeights.from_mapping({"best_prefix": "yes"})


def test_turning_term_of_a_port_that_barely_moves_cannot_beat_a_straight_line():
    # With shape coverage, a path 1 % of the target's length that happens to have the
    # target's turning function pays at least (nearly) what a straight segment along the
    # target's start pays; at full length the same shape pays nothing.
    target = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    w = ObjectiveWeights(lambda_turning=1.0, shape_coverage=0.5)
    tiny = objective_terms(0.01 * target, target, 0.3, w)
    line = objective_terms(np.array([[0.0, 0.0], [4.0, 0.0]]), target, 0.3, ObjectiveWeights(lambda_turning=1.0))
    full = objective_terms(target, target, 0.3, w)
    assert full.turning == pytest.approx(0.0, abs=1e-9)
    assert tiny.turning >= 0.97 * line.turning and line.turning == pytest.approx(math.pi / 2 / math.sqrt(2), rel=0.03)
