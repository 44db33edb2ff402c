"""Honeycomb layout, mask rule, connectivity and boundary smoothing."""

import numpy as np

from solver.geometry.continuum import build_continuum, cell_areas, smooth, solid_cells
from solver.inputs.honeycomb import honeycomb


def test_paper_honeycomb_counts_and_extent():
    mesh = honeycomb(25, 25, 1.0)
    assert len(mesh.cells) == 13 * 25 + 12 * 24 == 613
    assert len(mesh.nodes) == 1326
    x0, y0, x1, y1 = mesh.bounds
    assert np.isclose(x1 - x0, 25 * np.sqrt(3)) and np.isclose(y1 - y0, 38.0)
    assert list(mesh.cells[0]) == [53, 52, 51, 0, 1, 2]


def test_cells_are_regular_ccw_hexagons():
    mesh = honeycomb(7, 6, 2.0)
    areas = cell_areas(mesh.nodes, mesh.cells)
    np.testing.assert_allclose(areas, 1.5 * np.sqrt(3) * 4.0, rtol=1e-12)
    edge = np.linalg.norm(mesh.nodes[mesh.edges[:, 0]] - mesh.nodes[mesh.edges[:, 1]], axis=1)
    np.testing.assert_allclose(edge, 2.0, rtol=1e-12)


def test_even_row_count_drops_hanging_nodes():
    mesh = honeycomb(4, 4, 1.0)
    used = np.unique(mesh.cells)
    assert len(used) == len(mesh.nodes)  # every node belongs to a cell


def test_mask_voids_cells_whose_centroid_is_strictly_inside():
    mesh = honeycomb(5, 5, 1.0)
    c = mesh.centroids[7]
    exactly = np.array([[c[0] + 1.0, c[1], 1.0, 0, 0]])  # centroid on the circle: stays solid
    assert solid_cells(mesh, exactly)[7]
    inside = np.array([[c[0] + 0.999, c[1], 1.0, 0, 0]])
    assert not solid_cells(mesh, inside)[7]


def test_smoothing_moves_nodes_half_way_to_the_neighbour_chord():
    mesh = honeycomb(12, 3, 1.0)
    solid = np.ones(len(mesh.cells), dtype=bool)
    frozen = np.zeros(len(mesh.nodes), dtype=bool)
    frozen[0] = True
    bottom = np.flatnonzero(mesh.nodes[:, 1] < 0.3)
    interior = bottom[(mesh.nodes[bottom, 0] > 3) & (mesh.nodes[bottom, 0] < 17)]
    # A zig-zag node of height +-1/4 has both neighbours at -+1/4: half-way to their
    # chord is the mean line, so one Jacobi sweep flattens the straight edge exactly.
    x = smooth(mesh, solid, 1, frozen)
    np.testing.assert_allclose(x[interior, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(x[interior, 0], mesh.nodes[interior, 0], atol=1e-12)
    # A convex corner is cut: the corner node moves inwards, towards the centroid.
    corner = np.argmin(np.sum((mesh.nodes - [mesh.bounds[2], mesh.bounds[1]]) ** 2, axis=1))
    centre = mesh.nodes.mean(axis=0)
    x10 = smooth(mesh, solid, 10, frozen)
    assert np.linalg.norm(x10[corner] - centre) < np.linalg.norm(mesh.nodes[corner] - centre) - 0.05
    assert np.array_equal(x10[0], mesh.nodes[0])


def test_islands_are_removed_and_ports_checked(small_scene):
    mesh = small_scene.mesh
    # A vertical slot of masks through the middle separates the input from nothing
    # (all four corners are supported), but a ring around the output node cuts it off.
    out = mesh.nodes[small_scene.output_node]
    ring = np.array([[out[0], out[1], 2.5, 0, 0]])
    continuum, reason = build_continuum(small_scene, ring)
    assert continuum is None and "output port" in reason
    everything = np.array([[8.0, 6.0, 100.0, 0, 0]])
    continuum, reason = build_continuum(small_scene, everything)
    assert continuum is None and "no material" in reason


def test_kept_cells_are_edge_connected_to_supports(paper_scene):
    """A ring of masks cuts an island of solid cells out of the middle: it is removed."""
    centre, t = np.array([12.0, 19.0]), np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
    ring = np.column_stack([centre[0] + 4.0 * np.cos(t), centre[1] + 4.0 * np.sin(t), np.full(40, 1.4),
                            np.zeros(40), np.zeros(40)])  # voids the centroids 2.6 to 5.4 mm from the centre
    scene = paper_scene.with_changes(smoothing={"remove_unaffected_cells": False})
    island = np.linalg.norm(scene.mesh.centroids - centre, axis=1) < 2.5
    assert island.sum() >= 7  # premise: solid cells that only the ring separates from the supports
    continuum, reason = build_continuum(scene, ring)
    assert continuum is not None, reason
    kept_centroids = continuum.nodes[continuum.cells].mean(axis=1)
    assert np.linalg.norm(kept_centroids - centre, axis=1).min() > 2.5  # the island is gone
    assert len(continuum.cells) < len(scene.mesh.cells) - island.sum()
    # every kept cell reaches a supported node through shared edges
    cells = continuum.cells
    fixed_nodes = set(np.flatnonzero(continuum.fixed.any(axis=1)))
    reached = {i for i, c in enumerate(cells) if fixed_nodes & set(c)}
    frontier = list(reached)
    edge_sets = [{frozenset((c[k], c[(k + 1) % 6])) for k in range(6)} for c in cells]
    while frontier:
        i = frontier.pop()
        for j in range(len(cells)):
            if j not in reached and edge_sets[i] & edge_sets[j]:
                reached.add(j)
                frontier.append(j)
    assert len(reached) == len(cells)


def test_fidelity_preset_sets_defaults_and_keys_override_it():
    from solver import InputError, Scene
    from solver.inputs.presets import PRESETS

    base = {"supports": [{"box": [-1, -1, 0.5, 40]}], "input": {"point": [43, 19]}, "output": {"point": [43, 37]}}
    paper = Scene.from_mapping({**base, "fidelity": {"preset": "paper", "load_steps": 30}}).fidelity
    assert paper.quadrature == PRESETS["paper"]["quadrature"] and paper.load_steps == 30
    assert paper.gradient_correction == PRESETS["paper"]["gradient_correction"]
    import pytest

    with pytest.raises(InputError, match="fidelity.preset"):
        Scene.from_mapping({**base, "fidelity": {"preset": "fast"}})
