"""The objective's position term and the designer preset; the paper's objective is unchanged."""

import math

import numpy as np
import pytest

from campaign.search.objective import DESIGNER_WEIGHTS, ObjectiveWeights, objective_terms
from solver.errors import InputError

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
