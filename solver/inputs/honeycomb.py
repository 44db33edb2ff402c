"""Pointy-top honeycomb of the HoneyMesher convention.

Node rows j = 0..ny zig-zag; node (i, j) sits at x = i*a*sqrt(3)/2,
y = a*(1.5*j + 0.25*(-1)**(i+j)). Even cell rows hold nx cells, odd rows nx-1
(indented by half a cell on both sides). Cells list their six nodes
counter-clockwise from the upper-right vertex: [UR, top, UL, LL, bottom, LR].
For 25 x 25 cells of unit circumradius: 613 cells, 1326 nodes, 43.30 x 38.00 mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True, eq=False)
class Honeycomb:
    """The full, regular design region.

    Attributes
    ----------
    nodes : ndarray, shape (p, 2)
        Regular node positions (mm).
    cells : ndarray of int, shape (c, 6)
        Node indices per cell, counter-clockwise from the upper-right vertex.
    centroids : ndarray, shape (c, 2)
        Cell centres (mm).
    edges : ndarray of int, shape (e, 2)
        Unique undirected edges (node pairs, smaller index first).
    cell_edges : ndarray of int, shape (c, 6)
        Edge index of side k of each cell (side k joins local vertices k and k+1).
    radius : float
        Cell circumradius = edge length (mm).
    """

    nodes: np.ndarray
    cells: np.ndarray
    centroids: np.ndarray
    edges: np.ndarray
    cell_edges: np.ndarray
    radius: float

    @property
    def cell_area(self):
        """Area of one regular cell (mm^2)."""
        return 1.5 * np.sqrt(3.0) * self.radius**2

    @property
    def region_area(self):
        """Area of the full region, all cells solid (mm^2)."""
        return len(self.cells) * self.cell_area

    @property
    def bounds(self):
        """Node bounding box ``(xmin, ymin, xmax, ymax)`` (mm)."""
        lo, hi = self.nodes.min(axis=0), self.nodes.max(axis=0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def honeycomb(cells_x, cells_y, radius=1.0):
    """Build (and cache) the honeycomb of ``cells_x`` by ``cells_y`` cells.

    Parameters
    ----------
    cells_x, cells_y : int
        Cells per even row and number of cell rows.
    radius : float
        Circumradius (mm).
    """
    return _honeycomb_cached(int(cells_x), int(cells_y), float(radius))


@lru_cache(maxsize=8)
def _honeycomb_cached(cells_x, cells_y, radius):
    per_row = 2 * cells_x + 1
    i, j = np.meshgrid(np.arange(per_row), np.arange(cells_y + 1))
    i, j = i.ravel(), j.ravel()
    all_nodes = np.column_stack(
        [i * radius * np.sqrt(3.0) / 2.0, radius * (1.5 * j + 0.25 * (-1.0) ** (i + j))]
    )
    cells = []
    for row in range(cells_y):
        first = 0 if row % 2 == 0 else 1
        for k in range(first, cells_x):
            i0 = 2 * k - (row % 2)
            top, bottom = (row + 1) * per_row, row * per_row
            cells.append(
                [top + i0 + 2, top + i0 + 1, top + i0, bottom + i0, bottom + i0 + 1, bottom + i0 + 2]
            )
    cells = np.array(cells, dtype=np.int64)
    # Drop nodes no cell uses (the hanging corners of an even number of rows).
    used = np.unique(cells)
    renumber = -np.ones(len(all_nodes), dtype=np.int64)
    renumber[used] = np.arange(len(used))
    nodes, cells = all_nodes[used], renumber[cells]
    edges, cell_edges = _edges(cells)
    mesh = Honeycomb(nodes, cells, nodes[cells].mean(axis=1), edges, cell_edges, radius)
    for array in (mesh.nodes, mesh.cells, mesh.centroids, mesh.edges, mesh.cell_edges):
        array.setflags(write=False)
    return mesh


def _edges(cells):
    sides = np.stack([cells, np.roll(cells, -1, axis=1)], axis=2).reshape(-1, 2)
    keys = np.sort(sides, axis=1)
    edges, inverse = np.unique(keys, axis=0, return_inverse=True)
    return edges, inverse.reshape(cells.shape)
