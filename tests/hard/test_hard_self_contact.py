"""Hard cases: self-contact (grazing, folding, many pairs, with a disc, extreme loads).

Each case is sound (:func:`hardcase.run_case`: no exception, no NaN, documented
status, a hang guard) and, whenever it converges with self-contact built, its boundary
crosses itself at no converged level (checked here with an intersection test that
shares no code with the solver).
"""

import os

import numpy as np
import pytest

from solver import Design, Scene, Status

from hardcase import cell_index, run_case, sculpted
from helpers import config_path, crossing_segments

#: Statuses a self-contact case may end with: converged, or a documented physics stop.
SOUND = {Status.CONVERGED, Status.NOT_CONVERGED, Status.CONTACT_NOT_CONVERGED, Status.CONTACT_CHATTERING,
         Status.INVERTED_ELEMENT, Status.SINGULAR_SYSTEM, Status.TIMEOUT}


def c_scene(obstacles=(), mode="on", steps=5, mu=0.0):
    """The C of tests/test_self_contact.py: arms two cells thick, slit three rows."""
    scene = Scene.from_mapping({
        "domain": {"cells_x": 16, "cells_y": 7, "cell_radius": 1.0},
        "supports": [{"box": [-0.1, -1.0, 0.1, 20.0], "fix": "xy"}],
        "input": {"point": [26.0, 9.25], "direction": [0.0, -1.0]},
        "output": {"point": [26.0, 9.25]},
        "obstacles": [{"center": list(c), "radius": r} for c, r in obstacles],
        "smoothing": {"passes": 0, "remove_unaffected_cells": False},
        "effects": {"geometric_nonlinearity": True, "friction": mu, "self_contact": mode},
        "fidelity": {"load_steps": steps},
    })
    row, col = cell_index(scene.mesh)
    return scene, (row <= 1) | (row >= 5) | (col <= 3)


def no_crossing(result):
    """No member passes through another: no boundary edges cross deeper than 1e-3 of
    the median boundary edge at rest (a hexagon's edge is its cell radius, so this is
    the contact's penetration tolerance, contact.penetration_tol = 1e-3 cell radii)."""
    if result.ok:
        assert not result.crosses_itself
        assert crossing_segments(result.nodes, result.cells, result.displacements, depth_fraction=1e-3).max() == 0


@pytest.mark.parametrize("load", [26.0, 27.0, 28.0])
def test_grazing_self_contact(load):
    """Loads around the one at which the tip just reaches the lower arm."""
    scene, keep = c_scene()
    result = run_case(scene, sculpted(scene, keep, load), {Status.CONVERGED})
    no_crossing(result)
    assert all(level.max_penetration <= 1e-3 for level in result.self_contact)


def test_member_folding_onto_itself():
    """A large load folds the upper arm flat onto the lower one."""
    scene, keep = c_scene(steps=10)
    result = run_case(scene, sculpted(scene, keep, 300.0), SOUND)
    no_crossing(result)
    assert result.touches_itself is not None  # (slow: it may end as a documented timeout)


def test_many_simultaneous_self_contact_pairs():
    """A strip pressed flat onto a block (tests/test_self_contact.py): a whole face in contact."""
    from tests.test_self_contact import _pressed_strip

    system, disps, force, _ = _pressed_strip(mu=0.2, ratio=0.05, load=40.0, spread=True)
    assert np.all(np.isfinite(disps)) and np.all(np.isfinite(force))
    assert max(level.pairs for level in system.self_contact.history) >= 8
    assert system.self_contact.crossing_history[-1] == 0


def test_self_and_disc_contact_at_the_same_level():
    """A disc under the lower arm's tip: the upper arm pushes the lower one onto it."""
    scene, keep = c_scene(obstacles=[((24.5, -1.2), 1.0)], steps=8)
    result = run_case(scene, sculpted(scene, keep, 200.0), SOUND)
    no_crossing(result)
    both = [k for k, (level, disc) in enumerate(zip(result.self_contact, result.contact))
            if level.pairs and disc.active.any()]
    assert both, "self-contact and the disc must act at one level"


@pytest.mark.parametrize("load", [2000.0, -2000.0])
def test_extreme_load_on_the_paper_scene_with_self_contact(load):
    """+-2000 N (the paper's load bound) on the paper scene's I-frame (test_hard_loads)."""
    from test_hard_loads import frame

    scene = Scene.from_yaml(config_path("scenes", "paper2016.yaml"))
    scene = scene.with_changes(effects={"self_contact": "on"}, smoothing={"remove_unaffected_cells": False})
    design = sculpted(scene, frame(scene), load)
    result = run_case(scene, design, SOUND)
    no_crossing(result)


def campaign_case(name):
    """The paper scene as the main job analyses it (``rest_overlap: drop``) and a design of
    ``tests/hard/designs``."""
    scene = Scene.from_yaml(config_path("scenes", "paper2016.yaml")).with_changes(contact={"rest_overlap": "drop"})
    return scene, Design.from_yaml(os.path.join(os.path.dirname(__file__), "designs", name))


def test_indefinite_tangent_on_a_campaign_design():
    """A main-job design whose tangent turns indefinite under self-contact and disc contact.

    Newton's direction then climbs the potential; taken because the residual fell, such
    steps made the solve cycle between two states until the analysis failed. Reversed,
    they descend, and the analysis converges, crossing itself nowhere, with penetrations
    within the tolerance.
    """
    scene, design = campaign_case("indefinite.yaml")
    result = run_case(scene, design, {Status.CONVERGED})
    assert result.work["reversed_directions"] > 0  # the case meets an indefinite tangent
    no_crossing(result)
    delta = scene.contact.penetration_tol * scene.cell_radius
    assert all(level.max_penetration <= delta * (1 + 1e-9) for level in result.self_contact)
    assert all(level.max_penetration <= delta * (1 + 1e-9) for level in result.contact)


def test_lost_stability_ends_the_analysis_early():
    """A main-job design whose equilibrium path loses stability near a third of the load.

    Every retry there meets an indefinite tangent; ``limits.max_unstable_failures`` ends the
    analysis at the 6th such failed increment, with that reason, where without the budget it
    goes on failing at the same load until another budget ends it.
    """
    scene, design = campaign_case("unstable.yaml")
    early = run_case(scene, design, {Status.NOT_CONVERGED})
    late = run_case(scene.with_changes(limits={"max_unstable_failures": 0}), design, {Status.NOT_CONVERGED})
    assert "indefinite in 6 failed increments" in early.reason
    assert "indefinite" not in late.reason
    assert early.work["failed_increments"] < late.work["failed_increments"]
    assert early.work["reversed_directions"] >= 6
    assert early.load_reached <= late.load_reached
