"""Refinement below the cell (``fidelity.subcell``): mesh, element, beam theory, contact.

The quadratic triangles are checked against what does not depend on them: the cells they
cut (area, outline, conformity), the exact integrals of their shape functions, the patch
test of the element loop, and Timoshenko beam theory and the Bisshopp-Drucker elastica on
strips only two cells deep, where one element per cell is 15 % too stiff.
"""

import numpy as np
import pytest

from solver import Design, Scene, Status, analyze
from solver.geometry.continuum import build_continuum
from solver.geometry.subcell import MAX_LEVEL, p2_element_geometry, refine_continuum

from helpers import cantilever_scene, config_path
from test_beams import ELASTICA, _bending, _timoshenko_tip


@pytest.fixture(scope="module")
def design_continuum():
    """The continuum of a real mechanism: the main job's best design of chain 5."""
    scene = Scene.from_yaml(config_path("scenes", "paper2016.yaml"))
    design = Design.from_yaml(_design_path(5))
    continuum, reason = build_continuum(scene, design.masks)
    assert continuum is not None, reason
    return continuum


def _design_path(chain):
    import os

    return os.path.join(os.path.dirname(__file__), "hard", "designs", f"mainjob-chain{chain}.yaml")


def _sides(cells):
    """Undirected polygon sides of cells (c, n) with how many cells hold each."""
    sides = np.sort(np.stack([cells, np.roll(cells, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    return np.unique(sides, axis=0, return_counts=True)


def _outline(nodes, cells):
    """Total length (mm) of the sides that belong to one cell only."""
    sides, counts = _sides(cells)
    ends = nodes[sides[counts == 1]]
    return float(np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1).sum())


@pytest.mark.parametrize("level", range(1, MAX_LEVEL + 1))
def test_refined_cells_cover_the_cells_conformingly(design_continuum, level):
    coarse = design_continuum
    fine = refine_continuum(coarse, level)
    corners = fine.nodes[fine.cells[:, 0::2]]
    e1, e2 = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    area = 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    assert np.all(area > 0)
    # Every triangle lies in its parent cell, and together they tile it.
    parent_area = np.zeros(len(coarse.cells))
    local = np.searchsorted(coarse.cell_ids, fine.cell_ids)
    np.add.at(parent_area, local, area)
    from solver.geometry.continuum import cell_areas

    np.testing.assert_allclose(parent_area, cell_areas(coarse.nodes, coarse.cells), rtol=1e-12)
    # Conforming: no side is held by more than two triangles, and the outline is the cells'.
    _, counts = _sides(fine.cells)
    assert counts.max() == 2
    assert _outline(fine.nodes, fine.cells) == pytest.approx(_outline(coarse.nodes, coarse.cells), rel=1e-12)
    # Midside nodes sit at the midpoints of the corner-to-corner edges.
    for corner, mid in ((0, 1), (2, 3), (4, 5)):
        a, b = fine.nodes[fine.cells[:, corner]], fine.nodes[fine.cells[:, (corner + 2) % 6]]
        np.testing.assert_allclose(fine.nodes[fine.cells[:, mid]], 0.5 * (a + b), atol=1e-12)
    # The original nodes, ports among them, keep their indices and positions.
    np.testing.assert_array_equal(fine.nodes[: len(coarse.nodes)], coarse.nodes)
    assert (fine.input_node, fine.output_node) == (coarse.input_node, coarse.output_node)


def test_new_nodes_are_fixed_only_on_supported_sides(design_continuum):
    coarse = design_continuum
    fine = refine_continuum(coarse, 2)
    new = np.arange(len(coarse.nodes), len(fine.nodes))
    fixed_new = new[fine.fixed[new].any(axis=1)]
    assert len(fixed_new)  # the supports of the paper scene hold whole cell sides
    # Each fixed new node lies on a side of a coarse cell whose two ends are fixed.
    sides, _ = _sides(coarse.cells)
    both = sides[coarse.fixed[sides[:, 0]].all(axis=1) & coarse.fixed[sides[:, 1]].all(axis=1)]
    a, b = coarse.nodes[both[:, 0]], coarse.nodes[both[:, 1]]
    for p in fine.nodes[fixed_new]:
        t = np.clip(np.einsum("ij,ij->i", p - a, b - a) / np.einsum("ij,ij->i", b - a, b - a), 0, 1)
        assert np.min(np.linalg.norm(a + t[:, None] * (b - a) - p, axis=1)) < 1e-12
    # A side with a free end stays free along its length.
    free_sides = sides[~(coarse.fixed[sides[:, 0]] & coarse.fixed[sides[:, 1]]).any(axis=1)]
    a, b = coarse.nodes[free_sides[:, 0]], coarse.nodes[free_sides[:, 1]]
    quarter = np.concatenate([a + w * (b - a) for w in (0.25, 0.5, 0.75)])
    on_free_side = np.min(np.linalg.norm(fine.nodes[new][:, None] - quarter[None], axis=2), axis=1) < 1e-12
    assert on_free_side.any() and not fine.fixed[new[on_free_side]].any()


def test_p2_gradients_integrate_the_boundary_exactly(design_continuum):
    fine = refine_continuum(design_continuum, 1)
    geometry = p2_element_geometry(fine.nodes, fine.cells)
    corners = fine.nodes[fine.cells[:, 0::2]]
    # oint N_a n ds on a straight-sided P2 triangle: 1/6 of each adjacent side's (L n) at a
    # corner, 2/3 of its own side's at a midside node (Simpson's rule is exact for quadratics).
    side = np.roll(corners, -1, axis=1) - corners  # side k runs from corner k to k + 1
    ln = np.stack([side[..., 1], -side[..., 0]], axis=-1)  # length times outward normal
    exact = np.zeros((len(fine.cells), 6, 2))
    for k in range(3):
        exact[:, 2 * k] += ln[:, k] / 6.0 + ln[:, k - 1] / 6.0
        exact[:, 2 * k + 1] += 2.0 / 3.0 * ln[:, k]
    integrated = np.einsum("cq,cqnd->cnd", geometry.weights, geometry.dNdX)
    np.testing.assert_allclose(integrated, exact, atol=1e-12)
    np.testing.assert_allclose(geometry.weights.sum(axis=1), geometry.area, rtol=1e-12)


def test_refined_mesh_passes_the_large_strain_patch_test(design_continuum):
    """A homogeneous deformation leaves no force on any node that is not on the boundary."""
    from solver.mechanics._kernels import element_forces
    from solver.mechanics.material import lame

    fine = refine_continuum(design_continuum, 2)
    geometry = p2_element_geometry(fine.nodes, fine.cells)
    F = np.array([[1.15, 0.2], [-0.05, 0.9]])
    u = fine.nodes @ (F - np.eye(2)).T
    mu, lam = lame(2100.0, 0.3)
    _, r, _, bad = element_forces(u[fine.cells].reshape(len(fine.cells), 12), geometry.dNdX,
                                  geometry.weights, mu, lam, True, with_tangent=False)
    assert not bad.any()
    nodal = np.zeros((len(fine.nodes), 2))
    np.add.at(nodal, fine.cells, r.reshape(-1, 6, 2))
    sides, counts = _sides(fine.cells)
    inner = np.setdiff1d(np.arange(len(fine.nodes)), sides[counts == 1].ravel())
    scale = np.abs(r).max()
    assert np.abs(nodal[inner]).max() < 1e-10 * scale


@pytest.mark.parametrize("cells_y", [2, 4])
def test_thin_strip_matches_timoshenko_only_when_refined(cells_y):
    """Two cells deep, one element per cell is 15 % stiff; quadratic triangles are within 1.5 %."""
    scene, L, h = cantilever_scene(30, cells_y, 1.0, load_steps=1,
                                   effects={"geometric_nonlinearity": False, "contact": "off"})
    P = 0.01
    theory = _timoshenko_tip(scene, L, h, P)
    tips = [_tip_deflection(scene.with_changes(fidelity={"subcell": k}), P) / theory for k in (0, 1, 2)]
    # h is measured between the smoothed mean lines of wavy faces: about 1 % for two cells.
    assert abs(tips[1] - 1.0) < 0.015 and abs(tips[2] - 1.0) < 0.015
    assert tips[0] < tips[1] < tips[2]  # converging from the stiff side
    if cells_y == 2:
        assert tips[0] < 0.9  # the error the refinement removes


def test_thin_strip_large_deflection_matches_the_elastica():
    alpha = 2.0
    scene, L, h = cantilever_scene(40, 2, 1.0, load_steps=20, fidelity={"subcell": 1})
    P = alpha * _bending(scene, h) / L**2
    result = analyze(scene, Design(np.zeros((0, 5)), P))
    assert result.status is Status.CONVERGED, result.reason
    tip = result.path[-1] - result.path[0]
    v_ref, u_ref = ELASTICA[alpha]
    assert abs(tip[1] / L / v_ref - 1.0) < 0.03
    assert abs(-tip[0] / L / u_ref - 1.0) < 0.05


def _tip_deflection(scene, P):
    result = analyze(scene, Design(np.zeros((0, 5)), P))
    assert result.status is Status.CONVERGED, result.reason
    return (result.path[-1] - result.path[0])[1]


def test_refined_contact_design_keeps_its_contact_and_stays_sound():
    """A real mechanism whose members touch a disc and each other: at subcell 1 the contact
    is found on the refined boundary, nothing crosses, and the port moves further (softer)."""
    from campaign.studies.stress import soundness

    scene = Scene.from_yaml(config_path("scenes", "paper2016.yaml")).with_changes(
        contact={"rest_overlap": "drop"}, limits={"deadline": 300.0})
    design = Design.from_yaml(_design_path(5))
    coarse = analyze(scene, design)
    fine = analyze(scene.with_changes(fidelity={"subcell": 1}), design)
    assert coarse.status is Status.CONVERGED and fine.status is Status.CONVERGED, fine.reason
    assert not soundness(fine, 0.0, 300.0)
    assert fine.effects["contact"] and fine.crossings.max(initial=0) == 0
    disc_onset = [_first(r.load_factors, [np.any(level.active) for level in r.contact]) for r in (coarse, fine)]
    self_onset = [_first(r.load_factors, [np.any(level.touching) for level in r.self_contact]) for r in (coarse, fine)]
    assert None not in disc_onset and None not in self_onset
    # The softer analysis reaches the disc, and its own members, at a smaller load.
    assert disc_onset[1] < disc_onset[0] and self_onset[1] < self_onset[0]


def _first(factors, flags):
    hits = np.flatnonzero(flags)
    return float(factors[hits[0]]) if len(hits) else None


def test_subcell_level_is_validated():
    from solver import InputError
    from solver.inputs.yamlio import load_yaml_file

    data = load_yaml_file(config_path("scenes", "paper2016.yaml"))
    data.setdefault("fidelity", {})["subcell"] = 4
    with pytest.raises(InputError, match="fidelity.subcell"):
        Scene.from_mapping(data)
