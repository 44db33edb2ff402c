"""Path resolution: increments refined where the traced path turns; lift-off located like onsets."""

import numpy as np
import pytest

from solver import Design, analyze
from solver.inputs.scene import Obstacle

from helpers import cantilever_scene

NO_MASKS = np.zeros((0, 5))


def turns(path):
    """Turn (deg) of a polyline at each interior vertex (written out here)."""
    chords = np.diff(path - path[0], axis=0)
    keep = np.linalg.norm(chords, axis=1) > 1e-12
    chords = chords[keep]
    cross = chords[:-1, 0] * chords[1:, 1] - chords[:-1, 1] * chords[1:, 0]
    dot = np.sum(chords[:-1] * chords[1:], axis=1)
    return np.degrees(np.abs(np.arctan2(cross, dot)))


def bent_strip(**fidelity):
    """Clamped strip, dead tip load at 135 deg, PL^2/EI = 10: the tip path turns by ~100 deg."""
    phi = np.radians(135.0)
    scene, length, height = cantilever_scene(20, 2, input_direction=(np.cos(phi), np.sin(phi)))
    ei = scene.E / (1.0 - scene.nu**2) * scene.thickness * height**3 / 12.0
    result = analyze(scene.with_changes(fidelity=fidelity), Design(NO_MASKS, 10.0 * ei / length**2))
    assert result.ok, result.reason
    return result


@pytest.mark.parametrize("tol", [10.0, 2.5])
def test_the_traced_path_is_resolved_to_the_turn_tolerance(tol):
    plain = bent_strip(load_steps=5, turn_tol=0.0)
    assert len(plain.path) == 6 and turns(plain.path).max() > 3 * tol  # 5 chords cannot follow this turn
    result = bent_strip(load_steps=5, turn_tol=tol)
    step = result.load_factors
    assert np.all(np.diff(step) > 0.0) and step[-1] == 1.0
    assert set(np.round(np.arange(6) / 5, 12)) <= set(np.round(step, 12))  # nominal levels kept
    assert turns(result.path).max() <= tol * (1.0 + 1e-6)
    # The first chord leaves in the initial direction (the linear solution's), within half the tolerance.
    linear = analyze(cantilever_scene(20, 2, input_direction=(-np.sqrt(0.5), np.sqrt(0.5)),
                                      effects={"geometric_nonlinearity": False})[0], Design(NO_MASKS, 1.0))
    t0, first = linear.path[-1] - linear.path[0], result.path[1] - result.path[0]
    assert turns(np.array([-t0, [0.0, 0.0], first])).max() <= 0.5 * tol * (1.0 + 1e-6)
    # Resolution costs levels in proportion to the total turn over the tolerance, not more.
    assert len(step) - 1 <= 5 + 2.0 * turns(result.path).sum() / tol + 2


def test_finer_turn_tolerance_converges_to_the_finely_stepped_curve():
    from campaign.studies.accuracy import curve_distance

    fine = bent_strip(load_steps=200, turn_tol=0.0)
    errors = [curve_distance(bent_strip(load_steps=5, turn_tol=tol).path, fine.path)[0] for tol in (0.0, 10.0, 2.5)]
    # A chord of turn a sits about a/8 (rad) of its length off an arc: error ~ tol^2 once resolved.
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < errors[1] / 4.0


def lift_off_scene(load_steps, **changes):
    """The strip loaded down at its tip, a disc beside the tip: the tip's corner slides down the
    disc's flank and leaves it, a kink of the path where the disc lets go."""
    scene, length, height = cantilever_scene(40, 4, load_steps=load_steps, input_direction=(0.0, -1.0))
    xmax = float(scene.mesh.nodes[:, 0].max())
    scene = scene.with_changes(obstacles=(Obstacle((xmax + 2.5, -8.0), 3.5),), effects={"contact": "on"},
                               **changes)
    ei = scene.E / (1.0 - scene.nu**2) * scene.thickness * height**3 / 12.0
    return scene, Design(NO_MASKS, ei / length**2)


def contact_bracket(result):
    """(last level touched, first level open again) of the first lift-off."""
    active = np.array([bool(level.active.any()) for level in result.contact])
    first = int(np.argmax(active))
    assert active[first], "the disc was never touched"
    off = first + int(np.argmin(active[first:]))
    assert not active[off], "the disc never let go"
    return result.load_factors[off - 1], result.load_factors[off]


def test_lift_off_is_located_to_the_onset_tolerance():
    scene, design = lift_off_scene(10)
    result = analyze(scene, design)
    assert result.ok
    last_on, first_off = contact_bracket(result)
    step = scene.contact.onset_tol / scene.fidelity.load_steps
    assert first_off - last_on <= step * (1 + 1e-9)
    assert step <= 0.01  # 1 % of the load, like onsets at the default fidelity
    # Independently: 100 plain equal steps bracket the same lift-off to 1 % of the load.
    fine_scene, _ = lift_off_scene(100, contact={"onset_tol": 1.0}, limits={"deadline": 600.0})
    fine_on, fine_off = contact_bracket(analyze(fine_scene, design))
    assert fine_off - fine_on <= 1 / 100 + 1e-12
    assert max(last_on, fine_on) <= min(first_off, fine_off) + 1e-9  # the brackets overlap
