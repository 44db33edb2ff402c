"""Shared machinery of the hard-case catalogue (``tests/hard/test_hard_*.py``).

Every case runs :func:`solver.analyze` (with a deadline only a hang reaches) and checks, before
anything case-specific, that the result is *sound*: no exception (nor the status
``internal_error`` that :func:`analyze` turns one into), no NaN or infinity
anywhere, a ``converged`` status only with a complete path, and the status one
of those the case documents (:func:`run_case`).
"""

import time

import numpy as np

from solver import Design, Status, analyze

from campaign.studies.stress import soundness

#: The analysis' wall-clock deadline (s): far above any case's cost, so that outcomes are
#: decided by the solver's counted caps (increments, cut-backs, Newton iterations), not by
#: the machine's load; only a hang would reach it (pytest-timeout stops the test after).
HANG_GUARD_S = 300.0


def run_case(scene, design, allowed):
    """Analyse, check soundness and status; returns the Result.

    Parameters
    ----------
    scene : Scene
    design : Design
    allowed : iterable of Status
        The statuses this case documents.
    """
    t0 = time.perf_counter()
    result = analyze(scene, design, deadline=HANG_GUARD_S)
    problems = soundness(result, time.perf_counter() - t0, HANG_GUARD_S)
    assert not problems, f"{result.status.value}: {result.reason}; {problems}"
    allowed = set(allowed)
    names = sorted(s.value for s in allowed)
    assert result.status in allowed, f"{result.status.value} ({result.reason}) not in {names}"
    return result


def cell_index(mesh):
    """(row, column) of every cell of a honeycomb: arrays (c,), (c,) of int.

    Row j counts from the bottom; column i is the cell's x-centre in half cell
    widths, so cells of neighbouring rows that share an edge differ by one column.
    """
    a = mesh.radius
    c = mesh.centroids
    row = np.rint((c[:, 1] - c[:, 1].min()) / (1.5 * a)).astype(int)
    col = np.rint((c[:, 0] - c[:, 0].min()) / (np.sqrt(3.0) / 2.0 * a)).astype(int)
    return row, col


def sculpted(scene, keep, load, extra_masks=()):
    """A design that keeps exactly the cells ``keep`` (bool (c,)) of the scene's mesh.

    Every other cell gets a mask of radius 0.3 cell radii at its centroid (the mask
    rule voids a cell when its centroid is strictly inside a mask, and neighbouring
    centroids are sqrt(3) cell radii apart, so each mask voids its own cell only).
    ``extra_masks`` rows [x, y, r, s, f] are appended (discs).
    """
    mesh = scene.mesh
    void = mesh.centroids[~np.asarray(keep, dtype=bool)]
    masks = np.column_stack([void, np.full(len(void), 0.3 * mesh.radius), np.zeros(len(void)), np.zeros(len(void))])
    if len(extra_masks):
        masks = np.vstack([masks, np.asarray(extra_masks, dtype=float).reshape(-1, 5)])
    return Design(masks, load)


def interior_angles(nodes, cells):
    """Interior angle (degrees) at every vertex of counter-clockwise cells: (c, 6)."""
    p = nodes[cells]
    u = np.roll(p, 1, axis=1) - p  # to the previous vertex
    v = np.roll(p, -1, axis=1) - p  # to the next vertex
    cross = v[..., 0] * u[..., 1] - v[..., 1] * u[..., 0]
    return np.degrees(np.arctan2(cross, np.einsum("...k,...k->...", u, v))) % 360.0


def cell_area_fractions(result, scene):
    """Smoothed area of every analysed cell over a regular cell's area: (c,)."""
    from solver.geometry.continuum import cell_areas

    return cell_areas(result.nodes, result.cells) / scene.mesh.cell_area


def tip_angle(result, a, b):
    """Direction (degrees, from +x) of the segment from node a to node b at the last level."""
    x = result.nodes + result.displacements[-1]
    d = x[b] - x[a]
    return float(np.degrees(np.arctan2(d[1], d[0])))


ALL_PHYSICS = (Status.CONVERGED, Status.NOT_CONVERGED, Status.INVERTED_ELEMENT, Status.SINGULAR_SYSTEM,
               Status.NON_FINITE, Status.TIMEOUT, Status.CONTACT_NOT_CONVERGED, Status.CONTACT_CHATTERING,
               Status.INFEASIBLE)
