"""The objective's position term and the designer preset; the paper's objective is unchanged."""

import math

import numpy as np
import pytest

from campaign.search.objective import DESIGNER_WEIGHTS, ObjectiveWeights, objective_terms
from solver.inputs.errors import InputError

TARGET = np.array([[0.0, 0.0], [0.0, 2.0], [-1.0, 3.0]])


def rotated(points, deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return points @ np.array([[c, s], [-s, c]])


def test_paper_objective_has_no_position_term():
    terms = objective_terms(rotated(TARGET, 90), TARGET, 0.3)
    assert "position" not in terms.as_dict() and terms.position == 0
    assert ObjectiveWeights.from_mapping({}) == ObjectiveWeights.from_mapping("paper") == ObjectiveWeights()


def test_position_term_sees_rotation_that_the_shape_terms_do_not():
    w = ObjectiveWeights(lambda_position=10.0)
    same = objective_terms(TARGET + [7.0, -2.0], TARGET, 0.3, w)  # anchored: translation is free
    assert same.position == pytest.approx(0, abs=1e-12)
    turned = objective_terms(rotated(TARGET, 60), TARGET, 0.3, w)
    # Corresponding points of a copy rotated by a about the port are |p| * 2 sin(a/2) apart;
    # at 60 deg that is |p|: the term is lambda_p * mean |p| / L over the resampled points.
    from campaign.search.path_error import resample

    length = 2.0 + math.sqrt(2.0)
    mean_radius = float(np.mean(np.hypot(*resample(TARGET, 64).T)))
    assert turned.position == pytest.approx(10.0 * mean_radius / length, rel=1e-9)
    assert turned.shape_a == pytest.approx(same.shape_a, abs=1e-9)
    assert turned.total == pytest.approx(same.total + turned.position + turned.orientation, abs=1e-9)


def test_port_that_does_not_move_pays_the_mean_distance_of_the_target():
    w = ObjectiveWeights(lambda_position=1.0)
    terms = objective_terms([[3.0, 3.0]], TARGET, 0.3, w)
    from campaign.search.path_error import resample

    expected = float(np.mean(np.hypot(*resample(TARGET, 64).T))) / (2.0 + math.sqrt(2.0))
    assert terms.degenerate and terms.position == pytest.approx(expected)


def test_designer_preset_and_overrides():
    w = ObjectiveWeights.from_mapping({"preset": "designer", "lambda_volume": 5.0})
    assert w.lambda_position == DESIGNER_WEIGHTS["lambda_position"] > 0 and w.lambda_volume == 5.0
    assert ObjectiveWeights.from_mapping("designer") == ObjectiveWeights.designer()
    with pytest.raises(InputError, match="objective.preset"):
        ObjectiveWeights.from_mapping({"preset": "fast"})
    with pytest.raises(InputError, match="objective.lambda_position"):
        ObjectiveWeights.from_mapping({"lambda_position": -1})


def _shape_terms(points, w):
    t = objective_terms(points, TARGET, 0.3, w)
    return t.shape_a, t.shape_b


def test_shape_coverage_off_is_the_plain_shape_error():
    short = 0.05 * rotated(TARGET, 20)
    plain = ObjectiveWeights()
    assert _shape_terms(short, ObjectiveWeights(shape_coverage=0.0)) == _shape_terms(short, plain)


def test_short_path_cannot_beat_a_straight_line_on_shape():
    # A tiny copy of the target has zero FSD error (the descriptors are scale-free):
    # with coverage it pays the straight segment's shape error instead, by the blend
    # c s + (1 - c) max(s, s_line), c = L_a / (kappa L_d).
    w = ObjectiveWeights(shape_coverage=0.5)
    line = np.array([[0.0, 0.0], [0.0, 1.0]])
    line_a, line_b = _shape_terms(line, ObjectiveWeights())
    assert line_a + line_b > 0.1
    for scale, coverage in ((0.05, 0.1), (0.25, 0.5)):
        a, b = _shape_terms(scale * TARGET, w)
        assert a == pytest.approx((1 - coverage) * line_a, rel=1e-9)
        assert b == pytest.approx((1 - coverage) * line_b, rel=1e-9)
    assert _shape_terms(0.5 * TARGET, w) == pytest.approx((0.0, 0.0), abs=1e-12)


def test_with_coverage_a_longer_path_of_the_same_shape_never_scores_worse_on_shape():
    # Without coverage the shape terms of a scaled copy do not depend on its size, so
    # the search can improve a port that barely moves by reshaping its tiny path; with
    # it they never rise as the same shape grows, and fall while it is better than a
    # straight segment, until it covers kappa of the target's length.
    w = ObjectiveWeights(shape_coverage=0.5)
    wiggle = np.array([[0.0, 0.0], [0.3, 1.0], [-0.2, 2.0], [0.4, 3.0], [0.0, 3.6]])
    scales = np.linspace(0.02, 0.9, 12)
    for shape in (wiggle, rotated(TARGET, 40), TARGET):
        sums = np.array([sum(_shape_terms(s * shape, w)) for s in scales])
        assert np.all(np.diff(sums) <= 1e-12), sums
        plain = np.array([sum(_shape_terms(s * shape, ObjectiveWeights())) for s in scales])
        np.testing.assert_allclose(plain, plain[0], rtol=1e-9, atol=1e-12)
    target_sums = np.array([sum(_shape_terms(s * TARGET, w)) for s in scales[scales < 0.45]])
    assert np.all(np.diff(target_sums) < 0), target_sums


def test_shape_coverage_is_validated():
    assert ObjectiveWeights.designer().shape_coverage == DESIGNER_WEIGHTS["shape_coverage"] > 0
    with pytest.raises(InputError, match="objective.shape_coverage"):
        ObjectiveWeights.from_mapping({"shape_coverage": 1.5})
