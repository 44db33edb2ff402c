"""Helpers shared by the tests (import as ``from helpers import ...``)."""

import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


_SCRIPT = os.path.join(os.path.dirname(sys.executable), "ccm-campaign")
#: ``ccm-campaign`` for subprocesses: the script installed next to the running interpreter
#: (found without an activated venv), else the package run as a module.
CAMPAIGN = [_SCRIPT] if os.path.isfile(_SCRIPT) else [sys.executable, "-m", "campaign.cli"]


def config_path(*parts):
    """Absolute path of a file under ``configs/``."""
    return os.path.join(ROOT, "configs", *parts)


def grid_masks(nx, ny, box, radius, s=0.0, f=0.0):
    """A uniform nx x ny grid of masks over ``box`` = (x0, y0, x1, y1)."""
    x0, y0, x1, y1 = box
    xs = x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx
    ys = y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    n = nx * ny
    return np.column_stack([X.ravel(), Y.ravel(), np.full(n, radius), np.full(n, s), np.full(n, f)])


def cantilever_scene(cells_x=40, cells_y=4, radius=1.0, load_steps=10, **changes):
    """A honeycomb strip clamped at its left end, loaded vertically at the right end.

    Returns the scene and its geometric length L (clamp line to tip node, mm) and
    height h (between the smoothed top and bottom mean lines, mm).
    """
    from solver import Scene

    width = cells_x * np.sqrt(3.0) * radius
    height = 1.5 * cells_y * radius
    clamp = 0.9 * radius
    scene = Scene.from_mapping(
        {
            "name": "cantilever",
            "domain": {"cells_x": cells_x, "cells_y": cells_y, "cell_radius": radius},
            "supports": [{"box": [-0.1, -radius, clamp, height + radius], "fix": "xy"}],
            "input": {"point": [width, height / 2.0], "direction": [0.0, 1.0]},
            "output": {"point": [width, height / 2.0]},
            "smoothing": {"passes": 10, "remove_unaffected_cells": False},
            "effects": {"contact": "off"},
            "fidelity": {"load_steps": load_steps},
        }
    )
    if changes:
        scene = scene.with_changes(**changes)
    tip = scene.mesh.nodes[scene.input_node]
    return scene, float(tip[0] - np.sqrt(3.0) / 2.0 * radius), height


def wait_for(predicate, timeout=30.0):
    """Poll ``predicate`` every 50 ms until it is true (True) or ``timeout`` s pass (False)."""
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def steps_in(store):
    """Chain steps checkpointed in the store at ``store`` (0 while nothing is published)."""
    from campaign.service.store import HDF5Store

    try:
        return sum(c.steps for c in HDF5Store(store).read(resume=True).chains)
    except Exception:  # noqa: BLE001 - not written yet
        return 0


def crossing_segments(nodes, cells, displacements, depth_fraction=0.0):
    """Pairs of non-adjacent boundary edges that properly intersect, per level (written out here).

    ``depth_fraction`` > 0 leaves out crossings that moving one end point by less than
    that fraction of the median boundary edge length at rest would undo (the smallest
    distance of the four end points to the other edge's line): a contact's tolerated
    penetration, not a pass-through.
    """
    from solver.contact.discs import boundary_edges

    edges = boundary_edges(np.asarray(cells))
    rest = np.median(np.linalg.norm(nodes[edges[:, 1]] - nodes[edges[:, 0]], axis=1))
    tol = depth_fraction * rest
    counts = []
    for d in displacements:
        x = nodes + d
        a, b = x[edges[:, 0]], x[edges[:, 1]]
        n = 0
        for i in range(len(edges)):
            p, r = a[i], b[i] - a[i]
            q, s = a[i + 1:], b[i + 1:] - a[i + 1:]
            shared = np.isin(edges[i + 1:], edges[i]).any(axis=1)
            denom = r[0] * s[:, 1] - r[1] * s[:, 0]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((q[:, 0] - p[0]) * s[:, 1] - (q[:, 1] - p[1]) * s[:, 0]) / denom
                v = ((q[:, 0] - p[0]) * r[1] - (q[:, 1] - p[1]) * r[0]) / denom
            inside = (t > 1e-3) & (t < 1 - 1e-3) & (v > 1e-3) & (v < 1 - 1e-3)  # clear of the ends
            crossing = inside & ~shared & (denom != 0)
            if tol > 0.0 and crossing.any():
                crossing &= _undo_distance(p, r, q, s) > tol
            n += int(np.count_nonzero(crossing))
        counts.append(n)
    return np.array(counts)


def _undo_distance(p, r, q, s):
    """Smallest distance of the end points of edge p + r t and of edges q + s v (k, 2)
    to the other's line (mm)."""
    def line_distance(point, origin, direction):
        cross = direction[..., 0] * (point - origin)[..., 1] - direction[..., 1] * (point - origin)[..., 0]
        return np.abs(cross) / np.linalg.norm(direction, axis=-1)

    return np.minimum.reduce([
        line_distance(p, q, s), line_distance(p + r, q, s),
        line_distance(q, p, r), line_distance(q + s, p, r),
    ])


def stored_crossings(detail):
    """Crossing boundary segments per level of a stored best-design detail (store
    ``detail`` group: ``nodes``, ``cells``, ``displacements``): ndarray of int (n+1,)."""
    return crossing_segments(np.asarray(detail["nodes"], dtype=float), np.asarray(detail["cells"]),
                             np.asarray(detail["displacements"], dtype=float))

class CountingClock:
    """Stands in for ``time`` in the solver: the clock advances 1 s at every reading.

    The analysis reads it once to set its deadline and Newton (and the contact
    augmentations) once per iteration, so a deadline of k + 0.5 s allows a fixed amount
    of work (k Newton iterations without contact), whatever the machine's load.
    """

    @staticmethod
    def perf_counter():
        import time

        return time.perf_counter()

    def __init__(self):
        self.now = 0.0

    def monotonic(self):
        self.now += 1.0
        return self.now

    @classmethod
    def install(cls, monkeypatch):
        """Put one counting clock in place of ``time`` in every solver module that reads the clock."""
        import solver.analysis
        import solver.mechanics.newton
        import solver.stepping.contact_stepping

        clock = cls()
        for module in (solver.analysis, solver.mechanics.newton, solver.stepping.contact_stepping):
            monkeypatch.setattr(module, "time", clock)
        return clock


def pvd_levels(pvd_path):
    """(time, absolute .vtu path) of every data set of a ParaView ``.pvd`` collection, read with ElementTree."""
    import xml.etree.ElementTree as ET

    root = ET.parse(pvd_path).getroot()
    assert root.get("type") == "Collection"
    base = os.path.dirname(os.path.abspath(pvd_path))
    return [(float(d.get("timestep")), os.path.join(base, d.get("file"))) for d in root.iter("DataSet")]


def central_difference_tangent(term, u, state, free, h):
    """Central differences of ``term.evaluate(u, state).force`` in the ``free`` dofs:
    the (free, free) tangent a consistent linearisation must match."""
    K_fd = np.zeros((len(free), len(free)))
    for j, dof in enumerate(free):
        up, um = u.copy(), u.copy()
        up[dof] += h
        um[dof] -= h
        K_fd[:, j] = ((term.evaluate(up, state).force - term.evaluate(um, state).force) / (2 * h))[free]
    return K_fd
