"""From masks to the analysed continuum: material state, connectivity, boundary smoothing.

The steps follow the paper (section 4.1) with the choices documented in docs/scene.md:

1. a cell is void when its centroid lies strictly inside a mask (d < r);
2. only cells edge-connected to a supported node are kept (islands would make the
   tangent singular);
3. ``passes`` Jacobi sweeps move every free boundary node half-way to the clamped
   projection on the chord of its two boundary neighbours (the closed form of
   "project onto the segment joining the edge mid-points");
4. cells that smoothing left untouched (no node moved, no frozen node on the boundary)
   are removed (except cells holding a port node),
   islands are dropped again, positions are reset to the regular ones and smoothed again;
5. cells that smoothing shrank below ``min_cell_area`` of a regular cell are dropped
   (their nodes stay put) and connectivity is checked a last time.

Supported nodes and the input and output nodes never move.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..inputs.scene import support_mask


@dataclass(frozen=True)
class Continuum:
    """The solid part of one design, renumbered locally.

    Attributes
    ----------
    cell_ids : ndarray of int, shape (c,)
        Indices of the kept cells in the full honeycomb.
    node_ids : ndarray of int, shape (p,)
        Indices of the used nodes in the full honeycomb.
    nodes : ndarray, shape (p, 2)
        Smoothed reference positions (mm).
    cells : ndarray of int, shape (c, 6)
        Local node indices, counter-clockwise.
    fixed : ndarray of bool, shape (p, 2)
        Fixed displacement components.
    input_node, output_node : int
        Local indices of the ports.
    area : float
        Sum of the smoothed cell areas (mm^2).
    """

    cell_ids: np.ndarray
    node_ids: np.ndarray
    nodes: np.ndarray
    cells: np.ndarray
    fixed: np.ndarray
    input_node: int
    output_node: int
    area: float


def solid_cells(mesh, masks):
    """Cells whose centroid is not strictly inside any mask: bool array (c,)."""
    solid = np.ones(len(mesh.cells), dtype=bool)
    for x, y, r, _, _ in np.asarray(masks).reshape(-1, 5):
        if r > 0.0:
            d2 = (mesh.centroids[:, 0] - x) ** 2 + (mesh.centroids[:, 1] - y) ** 2
            solid &= d2 >= r * r
    return solid


@lru_cache(maxsize=8)
def _edge_cells(mesh):
    """Per edge, the (up to two) cells that share it; -1 where there is one."""
    flat = mesh.cell_edges.ravel()
    owner = np.repeat(np.arange(len(mesh.cells)), 6)
    order = np.argsort(flat, kind="stable")
    flat, owner = flat[order], owner[order]
    pairs = -np.ones((len(mesh.edges), 2), dtype=np.int64)
    first = np.r_[True, flat[1:] != flat[:-1]]
    pairs[flat[first], 0] = owner[first]
    pairs[flat[~first], 1] = owner[~first]
    return pairs


def connected_to(mesh, solid, anchor_nodes):
    """Solid cells edge-connected to a cell that holds one of ``anchor_nodes``.

    Parameters
    ----------
    mesh : Honeycomb
    solid : ndarray of bool, shape (c,)
    anchor_nodes : ndarray of int
        Nodes of the full mesh (supports).

    Returns
    -------
    ndarray of bool, shape (c,)
    """
    pairs = _edge_cells(mesh)
    inner = pairs[(pairs[:, 1] >= 0)]
    inner = inner[solid[inner[:, 0]] & solid[inner[:, 1]]]
    n = len(mesh.cells)
    graph = coo_matrix((np.ones(len(inner)), (inner[:, 0], inner[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    anchored_cells = solid & np.isin(mesh.cells, anchor_nodes).any(axis=1)
    keep_labels = np.unique(label[anchored_cells])
    return solid & np.isin(label, keep_labels)


def boundary_neighbours(mesh, solid):
    """The two boundary neighbours of every boundary node.

    Returns
    -------
    nodes : ndarray of int, shape (b,)
        Boundary nodes (full-mesh indices).
    neighbours : ndarray of int, shape (b, 2)
    """
    pairs = _edge_cells(mesh)
    count = solid[pairs[:, 0]].astype(int) + np.where(pairs[:, 1] >= 0, solid[pairs[:, 1]], False)
    edges = mesh.edges[count == 1]
    ends = np.concatenate([edges, edges[:, ::-1]])
    order = np.lexsort((ends[:, 1], ends[:, 0]))
    ends = ends[order]
    # In a honeycomb every boundary node has exactly two boundary edges.
    return ends[0::2, 0], np.column_stack([ends[0::2, 1], ends[1::2, 1]])


def smooth(mesh, solid, passes, frozen):
    """Boundary smoothing of the paper, Jacobi sweeps from the regular positions.

    Parameters
    ----------
    mesh : Honeycomb
    solid : ndarray of bool, shape (c,)
    passes : int
        Number of sweeps (beta).
    frozen : ndarray of bool, shape (p,)
        Nodes that never move.

    Returns
    -------
    ndarray, shape (p, 2)
        Smoothed positions of all nodes of the full mesh (mm).
    """
    x = mesh.nodes.copy()
    if passes == 0 or not solid.any():
        return x
    nodes, nb = boundary_neighbours(mesh, solid)
    movable = ~frozen[nodes]
    nodes, nb = nodes[movable], nb[movable]
    for _ in range(passes):
        p, a, b = x[nodes], x[nb[:, 0]], x[nb[:, 1]]
        chord = b - a
        t = np.einsum("ij,ij->i", p - a, chord) / np.maximum(np.einsum("ij,ij->i", chord, chord), 1e-300)
        q = a + np.clip(t, 0.0, 1.0)[:, None] * chord
        x[nodes] = 0.5 * (p + q)
    return x


def cell_areas(nodes, cells):
    """Signed polygon areas (mm^2) of ``cells`` over positions ``nodes``."""
    p = nodes[cells]
    q = np.roll(p, -1, axis=1)
    return 0.5 * np.sum(p[..., 0] * q[..., 1] - q[..., 0] * p[..., 1], axis=1)


def build_continuum(scene, masks):
    """Run steps 1-5 for one design.

    Returns
    -------
    continuum : Continuum or None
    reason : str
        Why the design is infeasible (empty when ``continuum`` is not None).
    """
    mesh = scene.mesh
    fixed_full = support_mask(scene)
    anchors = np.flatnonzero(fixed_full.any(axis=1))
    ports = np.array([scene.input_node, scene.output_node])
    frozen = fixed_full.any(axis=1)
    frozen[ports] = True

    solid = connected_to(mesh, solid_cells(mesh, masks), anchors)
    reason = _port_problem(mesh, solid, scene)
    if reason:
        return None, reason
    passes = scene.smoothing.passes
    x = smooth(mesh, solid, passes, frozen)
    if scene.smoothing.remove_unaffected_cells and passes > 0:
        affected = _touched_by_smoothing(mesh, solid, x) | np.isin(mesh.cells, ports).any(axis=1)
        solid = connected_to(mesh, solid & affected, anchors)
        reason = _port_problem(mesh, solid, scene)
        if reason:
            return None, reason
        x = smooth(mesh, solid, passes, frozen)
    areas = cell_areas(x, mesh.cells)
    tiny = areas < scene.smoothing.min_cell_area * mesh.cell_area
    if np.any(solid & tiny):
        solid = connected_to(mesh, solid & ~tiny, anchors)
        reason = _port_problem(mesh, solid, scene)
        if reason:
            return None, reason
    return _localise(mesh, solid, x, fixed_full, scene, areas), ""


def _touched_by_smoothing(mesh, solid, x):
    """Cells with a node that moved, or a frozen node on the boundary.

    A frozen (supported or port) boundary node would have moved had it been free, so
    its cells are boundary cells, not the "regular interior" cells the paper removes.
    """
    moved = np.any(np.abs(x - mesh.nodes) > 1e-12 * mesh.radius, axis=1)
    on_boundary = np.zeros(len(mesh.nodes), dtype=bool)
    on_boundary[boundary_neighbours(mesh, solid)[0]] = True
    return (moved | on_boundary)[mesh.cells].any(axis=1)


def _port_problem(mesh, solid, scene):
    if not solid.any():
        return "no material is connected to the supports"
    used = np.zeros(len(mesh.nodes), dtype=bool)
    used[mesh.cells[solid]] = True
    if not used[scene.input_node]:
        return "the input port is not in the material connected to the supports"
    if not used[scene.output_node]:
        return "the output port is not in the material connected to the supports"
    return ""


def _localise(mesh, solid, x, fixed_full, scene, areas):
    cell_ids = np.flatnonzero(solid)
    node_ids = np.unique(mesh.cells[cell_ids])
    local = -np.ones(len(mesh.nodes), dtype=np.int64)
    local[node_ids] = np.arange(len(node_ids))
    return Continuum(
        cell_ids=cell_ids,
        node_ids=node_ids,
        nodes=x[node_ids],
        cells=local[mesh.cells[cell_ids]],
        fixed=fixed_full[node_ids],
        input_node=int(local[scene.input_node]),
        output_node=int(local[scene.output_node]),
        area=float(areas[cell_ids].sum()),
    )
