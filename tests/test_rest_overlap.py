"""A design disc that meets the material at rest: void the design (paper) or drop the disc."""

import numpy as np
import pytest

from solver import Design, Scene, Status, analyze
from solver.inputs.errors import InputError


def beam(rest_overlap=None, obstacles=()):
    """A 20 x 3 cell cantilever clamped at x = 0, loaded down at its tip."""
    contact = {} if rest_overlap is None else {"rest_overlap": rest_overlap}
    return Scene.from_mapping({
        "domain": {"cells_x": 20, "cells_y": 3, "cell_radius": 1.0},
        "supports": [{"box": [-0.1, -1.0, 0.1, 10.0], "fix": "xy"}],
        "input": {"point": [17.3, 4.75], "direction": [0.0, -1.0]},
        "output": {"point": [34.64, 2.0]},
        "obstacles": [{"center": list(c), "radius": r} for c, r in obstacles],
        "smoothing": {"passes": 0, "remove_unaffected_cells": False},
        "effects": {"geometric_nonlinearity": False, "contact": "auto", "friction": 0.0},
        "fidelity": {"load_steps": 4},
        "contact": contact,
    })


# A small mask inside the beam: too small to void a cell, its disc (radius 0.25 mm) sits in
# the material. A second, clear disc below the beam stays in the analysis.
INSIDE = [9.96, 1.5, 0.5, 1.0, 0.5]
BELOW = [28.0, -4.0, 3.0, 1.0, 0.5]


def test_paper_rule_voids_the_design():
    result = analyze(beam(), Design(np.array([INSIDE]), 50.0))
    assert result.status is Status.INFEASIBLE and result.reason.startswith("disc penetrates material at rest")
    assert beam().contact.rest_overlap == "void"  # the default is the paper's rule


def test_dropped_disc_is_the_design_without_that_disc():
    dropped = analyze(beam("drop"), Design(np.array([INSIDE, BELOW]), 50.0))
    plain = analyze(beam("drop"), Design(np.array([[*INSIDE[:3], 0.0, 0.5], BELOW]), 50.0))
    assert dropped.status is Status.CONVERGED and plain.status is Status.CONVERGED
    assert list(dropped.dropped_discs) == [0] and len(plain.dropped_discs) == 0
    np.testing.assert_array_equal(dropped.path, plain.path)
    assert len(dropped.discs) == 2 and dropped.discs[0, 2] == pytest.approx(0.25)  # reported as designed
    assert not any(level.active[0] for level in dropped.contact)  # never active, never penetrating


def test_scene_obstacles_are_never_dropped():
    result = analyze(beam("drop", obstacles=[((10.0, 2.0), 0.2)]), Design(np.zeros((0, 5)), 50.0))
    assert result.status is Status.INFEASIBLE and "centre is inside" in result.reason


def test_bad_mode_names_the_field():
    with pytest.raises(InputError, match="contact.rest_overlap"):
        beam("ignore")


def test_campaign_chooses_the_rule_for_its_analyses(tmp_path):
    from campaign.service.config import campaign_scene, load_config
    from helpers import config_path

    def config(extra):
        path = tmp_path / f"c{len(extra)}.yaml"
        path.write_text(f"version: 1\nseed: 3\nevaluator: synthetic\nchains:\n"
                        f"  scenes: [{config_path('scenes', 'small.yaml')}]\n"
                        f"  targets: [{config_path('targets', 'kink1_mid_45.yaml')}]\n"
                        f"stopping: {{steps: 10}}\n{extra}")
        return load_config(str(path))

    scene = beam()
    plain, drop = config(""), config("evaluation: {rest_overlap: drop}\n")
    assert campaign_scene(plain.data, scene) is scene  # "scene": the scene file decides
    assert campaign_scene(drop.data, scene).contact.rest_overlap == "drop"
    assert plain.physics_sha256() != drop.physics_sha256()  # it changes trajectories: part of the identity
    with pytest.raises(InputError, match="evaluation.rest_overlap"):
        config("evaluation: {rest_overlap: maybe}\n")


def test_a_disc_below_the_penetration_tolerance_is_not_part_of_the_analysed_design():
    """A contact mask whose disc (radius r f) is no larger than delta inside the material is
    never simulated: the analysed design holds it at f = 0 under either rest rule, and that
    design traces bitwise the same path."""
    from solver import Design, Scene, analyze
    from solver.contact.discs import analysed_design, unsimulated_discs

    from helpers import config_path

    scene = Scene.from_yaml(config_path("scenes", "paper2016.yaml"))
    delta = scene.contact.penetration_tol * scene.cell_radius
    x, y = scene.mesh.centroids[len(scene.mesh.centroids) // 2]
    masks = np.array([[x + 0.3 * scene.cell_radius, y, 0.1, 1.0, 0.5 * delta / 0.1],  # in the material
                      [x + 6.0, y, 2.0, 1.0, 0.4]])
    design = Design(masks, 300.0)
    assert list(unsimulated_discs(scene, design)) == [0]
    for rule in ("void", "drop"):
        ruled = scene.with_changes(contact={"rest_overlap": rule})
        shown, dropped = analysed_design(ruled, design)
        assert shown.masks[0, 4] == 0.0 and shown.masks[1, 4] == 0.4 and len(dropped) == 0
        a, b = analyze(ruled, design), analyze(ruled, shown)
        assert a.status == b.status
        np.testing.assert_array_equal(a.path, b.path)
