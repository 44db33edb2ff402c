"""Self-contact between boundary segments of the deforming continuum.

The formulation (``docs/contact.md``, "Self-contact", has the choices and the reasons):

* **Pairs.** Node-to-segment, two passes with half weights: every boundary node is a
  slave against every boundary edge it may meet (the master), so both sides of a
  contact are slave once and the pair forces are equal and opposite by construction.
  The gap is the distance of the slave node to the master edge's line along the
  master's outward normal; a pair acts only while the node projects onto the edge.
* **Never candidates.** A node and the edges within ``NEIGHBOUR_STEPS`` boundary steps
  of it (its own edges and their neighbours); pairs that touch at rest (reference
  distance below the penetration tolerance) and pairs whose node lies behind the
  edge at rest within ``BEHIND_CELLS`` cell radii (the other face of the same member).
  A free pair also acts only while its gap is above ``-DEPTH_CELLS`` cell radii.
* **Broad phase.** ``auto`` builds the term only when the displacement bound of the
  disc contact lets some candidate pair meet. The pairs themselves are searched per
  increment on the current boundary (a uniform grid of the boundary edges,
  :func:`candidate_keys`); after convergence the search is repeated at the end state
  and the increment is redone if it finds a pair that acts.
* **Augmented Lagrangian** with the same nested Uzawa update, frozen flags and
  re-checks as the disc contact, and Coulomb friction by return mapping on the slip
  along the master edge (mu > 0 only).
* **Crossings.** :func:`boundary_crossings` counts the pairs of boundary edges that
  cross deeper than the crossing tolerance; every analysis checks its converged
  levels with it, whatever the effect switch.

The numba kernels are in :mod:`solver.contact._self_contact_kernels`; their NumPy twins are
:func:`normal_self_contact_numpy`, :func:`friction_self_contact_numpy`,
:func:`near_pairs` with :func:`candidate_rule` (the grid search),
:func:`boundary_crossings_numpy` and :func:`step_fraction_numpy`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree

from . import _self_contact_kernels as kernels
from ._self_contact_kernels import FREE, FROZEN_OFF, FROZEN_ON
from .discs import _cross, boundary_edges, count_and_freeze, displacement_bound, next_edges

#: Boundary steps within which a node and an edge are never a pair (its own two edges
#: and their neighbours along the boundary).
NEIGHBOUR_STEPS = 1
#: A node behind an edge's line at rest and closer than this (cell radii) is on
#: another face of the same member: never a pair.
BEHIND_CELLS = 2.5
#: A free pair acts only while its gap is above minus this (cell radii).
DEPTH_CELLS = 0.5
#: Newton steps are capped where an eligible pair would first go deeper than this (cell radii).
STEP_DEPTH_CELLS = 0.05
#: The cap never shortens a Newton step below this fraction.
MIN_STEP_FRACTION = 1e-3
#: Search radius (cell radii) around the boundary at the start of an increment and at
#: its predictor; a pair the end state needs but the search missed makes the
#: increment be redone with the pairs of both ends.
SEARCH_CELLS = 0.25
#: Contact nodes within this many boundary steps of each other belong to one contact
#: region: a contact that spreads along a face by less per increment is not a new one.
REGION_STEPS = 3
#: Crossings shallower than this multiple of the penetration tolerance are the
#: tolerated penetration of a contact, not a pass-through.
CROSSING_TOL_FACTOR = 10.0


# -- geometry ------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Boundary:
    """Boundary loops of the reference continuum.

    Attributes
    ----------
    edges : ndarray of int, shape (ne, 2)
        Boundary edges, material on the left.
    nodes : ndarray of int, shape (nb,)
        Boundary nodes (each starts exactly one edge).
    loop, position, loop_length : ndarray of int, shape (p,)
        Per node: its loop, its index along the loop and the loop's node count (-1 off
        the boundary).
    tributary : ndarray, shape (p,)
        Half the reference length of the node's two boundary edges (mm), 0 elsewhere.
    """

    edges: np.ndarray
    nodes: np.ndarray
    loop: np.ndarray
    position: np.ndarray
    loop_length: np.ndarray
    tributary: np.ndarray


def boundary_loops(nodes, cells):
    """The :class:`Boundary` of a continuum (reference positions ``nodes``, (p, 2))."""
    edges = boundary_edges(cells)
    p = len(nodes)
    loop, position, loop_length = np.full(p, -1), np.full(p, -1), np.full(p, -1)
    tributary = np.zeros(p)
    if len(edges) == 0:
        return Boundary(edges, np.zeros(0, dtype=np.int64), loop, position, loop_length, tributary)
    nxt = next_edges(edges)
    seen = np.zeros(len(edges), dtype=bool)
    label = 0
    for start in range(len(edges)):
        if seen[start]:
            continue
        members, e = [], start
        while not seen[e] and len(members) <= len(edges):
            seen[e] = True
            members.append(e)
            e = nxt[e]
        starts = edges[members, 0]
        loop[starts], position[starts], loop_length[starts] = label, np.arange(len(members)), len(members)
        label += 1
    length = np.linalg.norm(nodes[edges[:, 1]] - nodes[edges[:, 0]], axis=1)
    np.add.at(tributary, edges[:, 0], 0.5 * length)
    np.add.at(tributary, edges[:, 1], 0.5 * length)
    return Boundary(edges, np.unique(edges[:, 0]), loop, position, loop_length, tributary)


def _steps_apart(boundary, i, j):
    """Boundary steps between nodes i and j along their loop (large if on different loops)."""
    same = boundary.loop[i] == boundary.loop[j]
    d = np.abs(boundary.position[i] - boundary.position[j])
    d = np.minimum(d, boundary.loop_length[i] - d)
    return np.where(same, d, np.iinfo(np.int64).max)


def _line_gap_and_distance(x, s, a, b):
    """Signed distance of s to the line of a -> b (outward positive) and to the segment."""
    e = x[b] - x[a]
    length = np.linalg.norm(e, axis=1)
    r = x[s] - x[a]
    line = (e[:, 1] * r[:, 0] - e[:, 0] * r[:, 1]) / length
    t = np.clip(np.einsum("ij,ij->i", r, e) / length**2, 0.0, 1.0)
    return line, np.linalg.norm(r - t[:, None] * e, axis=1)


def candidate_rule(boundary, reference, s, m, clearance, behind):
    """Pairs (s, m) that may ever be in contact, by the rules of the module docstring.

    Parameters
    ----------
    boundary : Boundary
    reference : ndarray, shape (p, 2)
    s, m : ndarray of int, shape (j,)
        Slave nodes and master edges.
    clearance, behind : float
        Touching-at-rest distance and the behind radius (mm).

    Returns
    -------
    ndarray of bool, shape (j,)
    """
    a, b = boundary.edges[m, 0], boundary.edges[m, 1]
    far = np.minimum(_steps_apart(boundary, s, a), _steps_apart(boundary, s, b)) > NEIGHBOUR_STEPS
    line, dist = _line_gap_and_distance(reference, s, a, b)
    return far & (dist >= clearance) & ~((line < clearance) & (dist < behind))


def _node_pairs(points, radius):
    """Pairs (i, j), i != j, of rows of ``points`` within ``radius`` (both orders)."""
    if len(points) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    return np.vstack([pairs, pairs[:, ::-1]]).astype(np.int64)


def near_pairs(boundary, x, radius):
    """(slave node, master edge) pairs whose current distance is at most ``radius``.

    Returns
    -------
    s, m : ndarray of int, shape (j,)
        Sorted by the key s * ne + m, without repeats.
    """
    ne = len(boundary.edges)
    if ne == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    longest = float(np.linalg.norm(x[boundary.edges[:, 1]] - x[boundary.edges[:, 0]], axis=1).max())
    nodes = boundary.nodes
    # A segment within radius of s has an end within radius + half its length of s.
    close = _node_pairs(x[nodes], radius + 0.5 * longest)
    if len(close) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    starting = np.full(len(x), -1, dtype=np.int64)
    starting[boundary.edges[:, 0]] = np.arange(ne)
    ending = np.full(len(x), -1, dtype=np.int64)
    ending[boundary.edges[:, 1]] = np.arange(ne)
    s = np.concatenate([nodes[close[:, 0]]] * 2)
    m = np.concatenate([starting[nodes[close[:, 1]]], ending[nodes[close[:, 1]]]])
    keys = np.unique(s * ne + m)
    s, m = keys // ne, keys % ne
    ends = boundary.edges[m]
    keep = (s != ends[:, 0]) & (s != ends[:, 1])
    _, dist = _line_gap_and_distance(x, s[keep], ends[keep, 0], ends[keep, 1])
    s, m = s[keep], m[keep]
    inside = dist <= radius
    return s[inside], m[inside]


def candidate_keys(boundary, reference, x, radius, clearance, behind):
    """Keys s * ne + m (sorted) of the candidate pairs within ``radius`` at ``x``.

    The grid kernel :func:`solver.contact._self_contact_kernels.candidate_pairs`; its NumPy twin
    is :func:`near_pairs` followed by :func:`candidate_rule` (same pairs).

    Parameters
    ----------
    boundary : Boundary
    reference, x : ndarray, shape (p, 2)
        Reference and current node positions (mm).
    radius, clearance, behind : float
        Search radius, touching-at-rest distance and behind radius (mm).

    Returns
    -------
    ndarray of int, shape (j,)
    """
    nodes = boundary.nodes
    if len(boundary.edges) == 0 or not np.all(np.isfinite(x[nodes])):
        return np.zeros(0, dtype=np.int64)
    out = np.empty(8 * len(nodes), dtype=np.int64)
    while True:
        count = kernels.candidate_pairs(x, reference, nodes, boundary.edges, boundary.loop, boundary.position,
                                        boundary.loop_length, float(radius), float(clearance), float(behind),
                                        NEIGHBOUR_STEPS, out)
        if count <= len(out):
            return np.sort(out[:count])
        out = np.empty(count, dtype=np.int64)


def boundary_crossings(x, edges, tol, nodes=None):
    """Pairs of boundary edges that cross deeper than ``tol`` (mm).

    The grid kernel :func:`solver.contact._self_contact_kernels.crossing_pairs`; its NumPy twin
    is :func:`boundary_crossings_numpy` (same pairs, same order). ``nodes`` are the
    boundary nodes (default: the edges' start nodes). Parameters and return value as
    in the twin.
    """
    if len(edges) < 2 or not np.all(np.isfinite(x)):
        return np.zeros((0, 2), dtype=np.int64)
    nodes = np.unique(edges[:, 0]) if nodes is None else nodes
    out = np.empty((16, 2), dtype=np.int64)
    while True:
        count = kernels.crossing_pairs(x, nodes, edges, float(tol), out)
        if count <= len(out):
            pairs = out[:count]
            return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
        out = np.empty((count, 2), dtype=np.int64)


def boundary_crossings_numpy(x, edges, tol):
    """Pairs of boundary edges that cross deeper than ``tol`` (mm).

    Edges sharing a node never count. The depth of a crossing is how far the deeper
    end of each segment lies behind the other one, the smaller of the two
    (:func:`solver.contact._self_contact_kernels.crossing_depths`), so the tolerated penetration
    of a contact (a node a few um inside an edge) is not a crossing.

    Parameters
    ----------
    x : ndarray, shape (p, 2)
        Deformed node positions (mm).
    edges : ndarray of int, shape (ne, 2)
    tol : float

    Returns
    -------
    ndarray of int, shape (j, 2)
        Edge pairs (i < j) that cross.
    """
    if len(edges) < 2 or not np.all(np.isfinite(x)):
        return np.zeros((0, 2), dtype=np.int64)
    mid = 0.5 * (x[edges[:, 0]] + x[edges[:, 1]])
    half = 0.5 * np.linalg.norm(x[edges[:, 1]] - x[edges[:, 0]], axis=1)
    pairs = cKDTree(mid).query_pairs(2.0 * float(half.max()) + 1e-12, output_type="ndarray").astype(np.int64)
    if len(pairs) == 0:
        return pairs.reshape(0, 2)
    shared = (edges[pairs[:, 0], :, None] == edges[pairs[:, 1], None, :]).any(axis=(1, 2))
    pairs = pairs[~shared]
    depth = np.zeros(len(pairs))
    kernels.crossing_depths(x, edges, pairs[:, 0], pairs[:, 1], depth)
    pairs = np.sort(pairs[depth > tol], axis=1)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def swept_pairs(boundary, x0, x1):
    """(slave node, master edge) pairs whose paths may meet while the boundary moves
    linearly from ``x0`` to ``x1`` (both (p, 2), mm): a conservative broad phase.

    Every point of a node's path lies within half its motion of the path's midpoint,
    every point of an edge at any time within half its longest length plus half the
    larger motion of its ends of the edge's midpoint halfway; pairs farther apart
    than the sum cannot meet.

    Returns
    -------
    s, m : ndarray of int, shape (j,)
        Without a node's own edges.
    """
    edges, nodes = boundary.edges, boundary.nodes
    if len(edges) < 2:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    xm = 0.5 * (x0 + x1)
    motion = np.linalg.norm(x1 - x0, axis=1)
    length = np.maximum(np.linalg.norm(x0[edges[:, 1]] - x0[edges[:, 0]], axis=1),
                        np.linalg.norm(x1[edges[:, 1]] - x1[edges[:, 0]], axis=1))
    reach = 0.5 * length + 0.5 * np.maximum(motion[edges[:, 0]], motion[edges[:, 1]])
    mid = 0.5 * (xm[edges[:, 0]] + xm[edges[:, 1]])
    radius = 0.5 * float(motion[nodes].max()) + float(reach.max()) + 1e-12
    close = cKDTree(xm[nodes]).sparse_distance_matrix(cKDTree(mid), radius, output_type="ndarray")
    i, m = close["i"].astype(np.int64), close["j"].astype(np.int64)
    s = nodes[i]
    keep = (close["v"] <= 0.5 * motion[s] + reach[m] + 1e-12) & (s != edges[m, 0]) & (s != edges[m, 1])
    order = np.argsort(s[keep] * len(edges) + m[keep], kind="stable")  # in key order, whatever the tree's
    return s[keep][order], m[keep][order]


def swept_entries(x0, x1, s, a, b, tol):
    """When each node entered its edge, for nodes that then went deeper than ``tol``.

    The node ``s`` and the edge ``a -> b`` (material on its left) move linearly from
    ``x0`` to ``x1``; t is the fraction of that motion. The node's signed depth behind
    the edge's line times the edge length is the quadratic cross(b - a, s - a) in t. A
    pair counts when the node was outside at t = 0, first crossed the line where it
    projects onto the edge (it entered through this edge), and later, still over the
    edge, lay deeper than ``tol`` (mm). The depth over the edge is largest at an end of
    [entry, 1], at the quadratic's apex or where the node's projection leaves the
    edge, so those times are checked.

    Parameters
    ----------
    x0, x1 : ndarray, shape (p, 2)
        Positions at the start and the end of the increment (mm).
    s, a, b : ndarray of int, shape (j,)
    tol : float

    Returns
    -------
    ndarray, shape (j,)
        Entry fraction in [0, 1]; inf where the pair did not go deeper than ``tol``.
    """
    from .discs import _critical_times, _first_root, _unit_roots

    q0, q1 = x0[b] - x0[a], x1[b] - x1[a]  # edge vectors
    p0, p1 = x0[s] - x0[a], x1[s] - x1[a]  # node relative to the edge start
    dq, dp = q1 - q0, p1 - p0
    a2, a1, a0 = _cross(dq, dp), _cross(q0, dp) + _cross(dq, p0), _cross(q0, p0)
    entry = _first_root(a2, a1, a0)
    entered = (a0 < 0.0) & _over_edge(entry, q0, dq, p0, dp)
    # p.q and p.q - q.q as quadratics: where the projection crosses the edge's ends
    pq = (np.einsum("ij,ij->i", dp, dq), np.einsum("ij,ij->i", p0, dq) + np.einsum("ij,ij->i", dp, q0),
          np.einsum("ij,ij->i", p0, q0))
    qq = (np.einsum("ij,ij->i", dq, dq), 2.0 * np.einsum("ij,ij->i", q0, dq), np.einsum("ij,ij->i", q0, q0))
    times = [*_critical_times(a2, a1), *_unit_roots(*pq), *_unit_roots(*(u - v for u, v in zip(pq, qq)))]
    deep = np.zeros(len(s), dtype=bool)
    for t in times:
        t = np.where(np.isfinite(t), np.maximum(t, np.where(entered, entry, 0.0)), 1.0)
        length = np.linalg.norm(q0 + t[:, None] * dq, axis=1)
        deep |= (a2 * t * t + a1 * t + a0 > tol * length) & _over_edge(t, q0, dq, p0, dp)
    return np.where(entered & deep, entry, np.inf)


def _over_edge(t, q0, dq, p0, dp, slack=1e-9):
    """The node projects onto the edge (to ``slack`` of its length) at times t (inf: no)."""
    ok = np.isfinite(t)
    tt = np.where(ok, t, 0.0)[:, None]
    q, p = q0 + tt * dq, p0 + tt * dp
    sigma = np.einsum("ij,ij->i", p, q) / np.maximum(np.einsum("ij,ij->i", q, q), 1e-300)
    return ok & (sigma >= -slack) & (sigma <= 1.0 + slack)


def crossing_counts(nodes, cells, displacements, tol):
    """Crossing boundary-edge pairs at every level: ndarray of int, shape (n+1,).

    ``displacements`` has shape (n+1, p, 2) (mm); ``tol`` as in :func:`boundary_crossings`.
    """
    edges = boundary_edges(np.asarray(cells))
    starts = np.unique(edges[:, 0])
    return np.array([len(boundary_crossings(nodes + d, edges, tol, starts)) for d in displacements], dtype=np.int64)


# -- per-analysis data ----------------------------------------------------------------------


@dataclass
class SelfContactState:
    """Pair set and history of one analysis (copied on snapshot).

    The pair set lives here, not in the term, so that restoring a snapshot also
    restores the pairs that were searched for the increment.

    Attributes
    ----------
    keys : ndarray of int, shape (m,)
        s * ne + m per pair, sorted.
    lam_n, lam_t : ndarray, shape (m,)
        Normal (>= 0) and tangential multipliers (MPa).
    xi0 : ndarray, shape (m,)
        Stick anchor: parameter of the master's material point (-).
    anchored : ndarray of bool, shape (m,)
    mode, fmode : ndarray of int8, shape (m,)
    eligible : ndarray of bool, shape (m,)
        The node was not deeper than ``depth`` behind the edge at the start of the
        increment (set by :meth:`SelfContactTerm.search`).
    """

    keys: np.ndarray
    lam_n: np.ndarray
    lam_t: np.ndarray
    xi0: np.ndarray
    anchored: np.ndarray
    mode: np.ndarray
    fmode: np.ndarray
    eligible: np.ndarray
    frozen: bool = False
    iterations: int = 0
    last: object = None

    HISTORY = ("lam_n", "lam_t", "xi0", "anchored")

    @classmethod
    def empty(cls, keys):
        m = len(keys)
        return cls(np.asarray(keys, dtype=np.int64), np.zeros(m), np.zeros(m), np.zeros(m), np.zeros(m, dtype=bool),
                   np.zeros(m, dtype=np.int8), np.zeros(m, dtype=np.int8), np.ones(m, dtype=bool))

    def copy(self):
        return SelfContactState(
            self.keys.copy(), *(getattr(self, name).copy() for name in self.HISTORY), self.mode.copy(),
            self.fmode.copy(), self.eligible.copy(), self.frozen, self.iterations, None,
        )

    def with_keys(self, keys):
        """The state on another pair set: kept pairs keep their history, new ones start open."""
        new = SelfContactState.empty(keys)
        where = np.searchsorted(self.keys, new.keys)
        where = np.minimum(where, max(len(self.keys) - 1, 0))
        kept = (len(self.keys) > 0) & (self.keys[where] == new.keys) if len(self.keys) else np.zeros(len(keys), bool)
        for name in self.HISTORY:
            getattr(new, name)[kept] = getattr(self, name)[where[kept]]
        return new


@dataclass
class SelfEvaluation:
    """Per-pair results of one evaluation (arrays of shape (m,))."""

    energy: float
    force: np.ndarray  #: (ndof,) N
    matrix: object  #: free x free tangent (csr) or None when no pair acts
    gap: np.ndarray
    xi: np.ndarray
    pressure: np.ndarray
    active: np.ndarray
    tau: np.ndarray
    trial: np.ndarray
    slip: np.ndarray
    friction: bool


@dataclass
class SelfAugmentation:
    converged: bool
    penetration: float  #: mm
    stick_slip: float  #: mm
    change: float  #: relative change of the multipliers' nodal forces


@dataclass(eq=False)
class SelfContactTerm:
    """Self-contact of one continuum; the object the load stepping talks to.

    Newton calls :meth:`add_to` per evaluation and :meth:`iteration` per iteration;
    the stepping calls :meth:`search` at the start of an increment, :meth:`recheck`,
    :meth:`augment` and :meth:`missed` after each converged solve, :meth:`commit`
    and :meth:`level_record` when it accepts an increment.
    """

    reference: np.ndarray  #: (p, 2) mm
    boundary: Boundary
    penalty: float  #: N/mm^3
    thickness: float  #: mm
    delta: float  #: penetration tolerance (mm)
    depth: float  #: mm
    step_depth: float  #: mm
    search_radius: float  #: mm
    behind: float  #: mm
    eps_t_factor: float
    mu: float
    settings: object
    free_of: np.ndarray = None  #: (ndof,) set by bind
    timings: dict = field(default_factory=dict)
    history: list = field(default_factory=list)  #: SelfContactLevel per accepted level
    crossing_history: list = field(default_factory=list)  #: crossing edge pairs per accepted level
    _friction_ran: bool = False
    _ran: bool = False
    _symmetric: bool = True

    def bind(self, layout, timings=None):
        self.free_of = np.asarray(layout.global_to_free, dtype=np.int64)
        if timings is not None:
            self.timings = timings
        return self

    @property
    def ne(self):
        return len(self.boundary.edges)

    @property
    def symmetric(self):
        """False while friction acts at an anchored pair (the tangent is then unsymmetric)."""
        return self._symmetric

    def initial_state(self):
        return SelfContactState.empty(np.zeros(0, dtype=np.int64))

    def effects_ran(self):
        return {"self_contact": True, "self_friction": self._friction_ran}

    def crossings(self, u):
        """Pairs of boundary edges crossing deeper than the crossing tolerance at ``u``."""
        x = self.reference + u.reshape(-1, 2)
        return len(boundary_crossings(x, self.boundary.edges, CROSSING_TOL_FACTOR * self.delta, self.boundary.nodes))

    def inverted_loops(self, u):
        """Boundary loops whose signed area at ``u`` has the other sign than at rest (a hole
        or a piece turned inside out, which edge crossings alone need not show)."""
        rest = self._loop_areas(self.reference)
        now = self._loop_areas(self.reference + u.reshape(-1, 2))
        return int(np.count_nonzero(np.sign(now) != np.sign(rest)))

    def _loop_areas(self, x):
        """Signed area of every boundary loop at positions ``x`` (mm^2; outer loops > 0, holes < 0)."""
        edges = self.boundary.edges
        loops = self.boundary.loop[edges[:, 0]]
        parts = 0.5 * _cross(x[edges[:, 0]], x[edges[:, 1]])
        return np.bincount(loops, weights=parts, minlength=int(loops.max(initial=-1)) + 1)

    # -- pair search --------------------------------------------------------------------
    def search(self, state, u_now, u_next=None, radius=None):
        """Pairs for the next solve: every pair within the search radius (or ``radius``,
        mm) of each other at ``u_now`` or ``u_next``, every pair the motion between them
        carries into each other, and every pair that carries a multiplier.

        Returns the state on the pair set.
        """
        t0 = time.perf_counter()
        x_now = self.reference + u_now.reshape(-1, 2)
        keys = [state.keys[(state.lam_n > 0.0) | (state.lam_t != 0.0)], self._near(x_now, self.search_radius)]
        if u_next is not None:
            x_next = self.reference + u_next.reshape(-1, 2)
            # and every pair the predicted motion carries into each other on the way
            far = self.search_radius if radius is None else max(radius, self.search_radius)
            keys.append(self._near(x_next, far))
            # Nodes and edges that move less than half the radius meet only pairs already
            # within the radius at the start; only a longer motion needs the sweep.
            if float(np.abs(x_next - x_now).max()) > 0.5 * self.search_radius / np.sqrt(2.0):
                keys.append(self._swept_keys(x_now, x_next, 0.0))
        keys = np.unique(np.concatenate(keys))
        new = state.with_keys(keys) if not np.array_equal(keys, state.keys) else state
        new.eligible = self._eligible(u_now, new.keys)
        self.timings["self_contact"] = self.timings.get("self_contact", 0.0) + time.perf_counter() - t0
        return new

    def _swept_keys(self, x0, x1, tol, skip=None):
        """Keys of the candidate pairs whose node enters the edge deeper than ``tol`` (mm)
        while the boundary moves linearly from ``x0`` to ``x1``, and their entry fractions.

        Pairs of the nodes ``skip`` (bool, (p,)) are left out. Returns the keys (sorted)
        when ``tol`` is 0 (the search), else the entry fractions of the caught pairs.
        """
        s, m = swept_pairs(self.boundary, x0, x1)
        keys = s * self.ne + m
        keep = np.ones(len(keys), dtype=bool) if skip is None else ~skip[s]
        keep[keep] = candidate_rule(self.boundary, self.reference, s[keep], m[keep], self.delta, self.behind)
        s, m, keys = s[keep], m[keep], keys[keep]
        entries = swept_entries(x0, x1, s, self.boundary.edges[m, 0], self.boundary.edges[m, 1], tol)
        caught = np.isfinite(entries)
        return np.unique(keys[caught]) if tol == 0.0 else entries[caught]

    def _near(self, x, radius):
        """Candidate pairs within ``radius`` at ``x`` (keys, sorted)."""
        return candidate_keys(self.boundary, self.reference, x, radius, self.delta, self.behind)

    def step_limit(self, u, du, state):
        """Longest Newton step (<= 1) that takes no eligible pair deeper than ``step_depth``.

        A full Newton step from an open contact can carry one member deep into (or
        through) another, where the penalty forces are huge and Newton crawls back with
        tiny line-search steps; capping the step at the first such penetration lets the
        contact take hold on the way (the idea of a continuous-collision line search).
        """
        if len(state.keys) == 0:
            return 1.0
        x0 = self.reference + u.reshape(-1, 2)
        x1 = x0 + du.reshape(-1, 2)
        alpha = kernels.step_fraction(x0, x1, state.keys // self.ne, state.keys % self.ne, self.boundary.edges,
                                      state.eligible, float(self.step_depth))
        return min(1.0, max(float(alpha), MIN_STEP_FRACTION))

    def gaps(self, u, keys):
        """Normal gaps (mm) of the pairs ``keys`` at ``u``: distance of the node to the edge's
        line along its outward normal."""
        x = self.reference + u.reshape(-1, 2)
        s, m = keys // self.ne, keys % self.ne
        return _line_gap_and_distance(x, s, self.boundary.edges[m, 0], self.boundary.edges[m, 1])[0]

    def _eligible(self, u, keys):
        """Pairs whose node is not deeper than ``depth`` behind the edge's line at ``u`` and,
        when behind it, seen by the edge through the material (:meth:`_in_sight`): decided
        in the configuration at the start of the increment, so a node that lies past another
        face (the far side of a thin tip) never acts on the edge."""
        x = self.reference + u.reshape(-1, 2)
        s, m = keys // self.ne, keys % self.ne
        line, _ = _line_gap_and_distance(x, s, self.boundary.edges[m, 0], self.boundary.edges[m, 1])
        eligible = line > -self.depth
        behind = np.flatnonzero(eligible & (line < 0.0))
        if len(behind):
            eligible[behind] = self._in_sight(x, s[behind], m[behind])
        return eligible

    def swept(self, u0, u1, state, touching=None):
        """Fraction of the increment at which a node first passed into an edge, hidden at its end.

        The boundary moves linearly from ``u0`` to ``u1``; a candidate pair (by the
        rules of :func:`candidate_rule`) whose node went deeper than ``step_depth``
        behind the edge during it is a contact that the end state does not show: a
        corner that went through a thin member and out, or a touch that opened again
        (:func:`swept_entries`). Nodes in contact at the start (``touching``, bool (p,))
        or acting as a slave at the end are left to the contact itself: the chord of a
        node sliding along a turning member cuts into it by far more than the tolerated
        penetration, which is no pass-through. ``step_depth`` (0.05 cell radii) is the
        depth at which a Newton step is already cut back, far above that chord's error
        on the levels' motions and far below a member's thickness.

        Returns
        -------
        float
            The earliest entry (0..1), inf when the sweep met nothing.
        """
        t0 = time.perf_counter()
        x0, x1 = self.reference + u0.reshape(-1, 2), self.reference + u1.reshape(-1, 2)
        skip = np.zeros(len(x0), dtype=bool) if touching is None else np.asarray(touching, dtype=bool).copy()
        if state.last is not None and len(state.keys):
            skip[state.keys[state.last.active] // self.ne] = True
        entries = self._swept_keys(x0, x1, self.step_depth, skip)
        self.timings["self_contact"] = self.timings.get("self_contact", 0.0) + time.perf_counter() - t0
        return float(entries.min()) if len(entries) else np.inf

    def contact_changes(self, touching, state):
        """Contacts that start and end within an increment, region by region.

        A contact spreading along a face is not a new contact; one that appears away
        from every contact of the start, or a contact of the start of which nothing is
        left, is. Regions are told apart along the boundary: nodes within
        ``REGION_STEPS`` boundary steps of each other belong together.

        Parameters
        ----------
        touching : ndarray of bool, shape (p,)
            Nodes in contact at the start of the increment (its last accepted level).
        state : SelfContactState
            At the end of the increment (its last evaluation).

        Returns
        -------
        new_keys : ndarray of int
            Acting pairs at the end whose node is away from every contact of the start.
        lifted : bool
            Some contact of the start has no contact left near it.
        """
        last = state.last
        acting = state.keys[last.active] if last is not None and len(state.keys) else state.keys[:0]
        end = np.zeros(len(touching), dtype=bool)
        s, m = acting // self.ne, acting % self.ne
        end[s] = True
        end[self.boundary.edges[m].ravel()] = True
        before, after = np.flatnonzero(touching), np.flatnonzero(end)
        new_keys = acting[~self._near_along(s, before)] if len(acting) else acting
        lifted = bool(len(before)) and not bool(np.all(self._near_along(before, after)))
        return new_keys, lifted

    def _near_along(self, nodes, others):
        """Per node of ``nodes``: some node of ``others`` lies within REGION_STEPS boundary steps."""
        if len(others) == 0 or len(nodes) == 0:
            return np.zeros(len(nodes), dtype=bool)
        steps = _steps_apart(self.boundary, nodes[:, None], others[None, :])
        return np.any(steps <= REGION_STEPS, axis=1)

    def missed(self, u, state):
        """True if a pair outside the state's set would act at ``u`` (the search was short)."""
        x = self.reference + u.reshape(-1, 2)
        keys = self._near(x, max(self.depth, self.delta))
        keys = keys[~np.isin(keys, state.keys)]
        if len(keys) == 0:
            return False
        s, m = keys // self.ne, keys % self.ne
        a, b = self.boundary.edges[m, 0], self.boundary.edges[m, 1]
        line, _ = _line_gap_and_distance(x, s, a, b)
        e = x[b] - x[a]
        xi = np.einsum("ij,ij->i", x[s] - x[a], e) / np.einsum("ij,ij->i", e, e)
        acts = (line < 0.0) & (line > -self.depth) & (xi >= 0.0) & (xi <= 1.0)
        return bool(np.any(acts & self._in_sight(x, s, m)))

    def _in_sight(self, x, s, m):
        """Nodes ``s`` that the edges ``m`` see through the material: the segment from the
        node's foot on the edge to the node crosses no other boundary edge.

        A node behind an edge's line but past another face (the far side of a thin tip,
        the void beyond a corner) does not penetrate that edge, however its line gap reads.
        Only the boundary edges near each segment are tested (a k-d tree of edge midpoints).
        """
        edges = self.boundary.edges
        a, b = x[edges[m, 0]], x[edges[m, 1]]
        e = b - a
        xi = np.clip(np.einsum("ij,ij->i", x[s] - a, e) / np.einsum("ij,ij->i", e, e), 0.0, 1.0)
        foot, node = a + xi[:, None] * e, x[s]
        c, d = x[edges[:, 0]], x[edges[:, 1]]
        half = 0.5 * np.linalg.norm(d - c, axis=1).max() + 0.5 * np.linalg.norm(node - foot, axis=1).max() + 1e-12
        near = cKDTree(0.5 * (foot + node)).sparse_distance_matrix(cKDTree(0.5 * (c + d)), half,
                                                                   output_type="ndarray")
        i, k = near["i"].astype(np.int64), near["j"].astype(np.int64)
        other = (k != m[i]) & (edges[k, 0] != s[i]) & (edges[k, 1] != s[i])
        i, k = i[other], k[other]
        p, q = foot[i], node[i]
        crosses = (np.sign(_cross(q - p, c[k] - p)) * np.sign(_cross(q - p, d[k] - p)) < 0) & \
            (np.sign(_cross(d[k] - c[k], p - c[k])) * np.sign(_cross(d[k] - c[k], q - c[k])) < 0)
        blocked = np.zeros(len(s), dtype=bool)
        blocked[i[crosses]] = True
        return ~blocked

    # -- Newton interface -----------------------------------------------------------------
    def prepare(self, state):
        state.iterations, state.frozen = 0, False
        state.mode[:] = FREE
        state.fmode[:] = FREE
        self._symmetric = not (self.mu > 0.0 and bool(np.any(state.anchored)))

    def pair_arrays(self, state):
        s, m = state.keys // self.ne, state.keys % self.ne
        w = 0.5 * self.boundary.tributary[s] * self.thickness  # two passes, half weight each
        return s, m, w, np.full(len(s), float(self.penalty))

    def evaluate(self, u, state, free=False, use_numba=True):
        """Force, tangent and per-pair results at ``u`` (``free`` ignores frozen flags)."""
        t0 = time.perf_counter()
        x = self.reference + u.reshape(-1, 2)
        s, m, w, eps = self.pair_arrays(state)
        n = len(s)
        mode = np.zeros(n, dtype=np.int8) if free else state.mode
        fmode = np.zeros(n, dtype=np.int8) if free else state.fmode
        force = np.zeros(u.size)
        rows, cols = np.empty(72 * n, dtype=np.int64), np.empty(72 * n, dtype=np.int64)
        vals = np.empty(72 * n)
        gap, xi, pressure, active = np.empty(n), np.empty(n), np.empty(n), np.empty(n, dtype=bool)
        normal_kernel = kernels.normal_self_contact if use_numba else normal_self_contact_numpy
        energy, count = normal_kernel(
            x, s, m, self.boundary.edges, self.free_of, eps, w, state.lam_n, mode, state.eligible,
            force, rows, cols, vals, gap, xi, pressure, active,
        )
        tau, trial, slip = np.zeros(n), np.zeros(n), np.zeros(n, dtype=bool)
        run_friction = self.mu > 0.0 and bool(np.any(active & state.anchored))
        if run_friction:
            friction_kernel = kernels.friction_self_contact if use_numba else friction_self_contact_numpy
            count = friction_kernel(
                x, s, m, self.boundary.edges, self.free_of, eps, w, active, pressure,
                state.lam_t, state.xi0, state.anchored, fmode, self.mu, self.eps_t_factor, count,
                force, rows, cols, vals, tau, trial, slip,
            )
            self._friction_ran = True
        matrix = None
        if count:
            nfree = int(self.free_of.max(initial=-1)) + 1
            matrix = coo_matrix((vals[:count], (rows[:count], cols[:count])), shape=(nfree, nfree)).tocsr()
        self.timings["self_contact"] = self.timings.get("self_contact", 0.0) + time.perf_counter() - t0
        return SelfEvaluation(float(energy), force, matrix, gap, xi, pressure, active, tau, trial, slip, run_friction)

    def add_to(self, u, state):
        """Energy (N mm), force (ndof,) and tangent (csr or None) for Newton.

        Returns ``(0.0, None, None)`` while no pair acts, so that a term that never
        touches leaves the path bitwise unchanged.
        """
        if len(state.keys) == 0:
            state.last = None
            return 0.0, None, None
        ev = self.evaluate(u, state)
        state.last = ev
        self._ran = True
        if not ev.active.any():
            return float(ev.energy), None, None
        return ev.energy, ev.force, ev.matrix

    def iteration(self, state):
        count_and_freeze(state, self.settings.freeze_after)

    # -- augmentation -----------------------------------------------------------------------
    def recheck(self, u, state):
        """Frozen flags that are wrong at ``u`` beyond the tolerance band (as for discs)."""
        if not state.frozen or len(state.keys) == 0:
            return 0
        ev = self.evaluate(u, state, free=True)
        band = self.penalty * self.delta
        trial = state.lam_n - self.penalty * ev.gap
        flips = np.count_nonzero((state.mode == FROZEN_ON) & (trial < -band))
        flips += np.count_nonzero((state.mode == FROZEN_OFF) & ev.active & (trial > band))
        if ev.friction:
            both = ev.active & state.anchored & (state.mode == FROZEN_ON)
            limit = self.mu * np.maximum(ev.pressure, 0.0)
            band_t = self.eps_t_factor * band
            flips += np.count_nonzero(both & (state.fmode == FROZEN_ON) & (np.abs(ev.trial) > limit + band_t))
            flips += np.count_nonzero(both & (state.fmode == FROZEN_OFF) & (np.abs(ev.trial) < limit - band_t))
        return int(flips)

    def augment(self, u, state, force_tol):
        """Uzawa update at the converged ``u``; convergence check (as for discs)."""
        if len(state.keys) == 0:
            return SelfAugmentation(True, 0.0, 0.0, 0.0)
        ev = self.evaluate(u, state)
        state.last = ev
        lam_n = np.where(ev.active, np.maximum(ev.pressure, 0.0), 0.0)
        lam_t, stick_slip = state.lam_t, 0.0
        if self.mu > 0.0:
            touching = ev.active & (ev.pressure > 0.0)
            stick = touching & state.anchored & ~ev.slip
            eps_t = self.eps_t_factor * self.penalty
            stick_slip = float((np.abs(ev.trial - state.lam_t) / eps_t)[stick].max(initial=0.0))
            lam_t = np.where(touching & state.anchored, ev.tau, 0.0)
            fresh = touching & ~state.anchored  # anchored where it touched, at this solution
            xi0 = np.where(fresh, ev.xi, state.xi0)
            new, old, carried = self._handover(u, state, fresh, touching)
            xi0[new], lam_t[new] = carried, state.lam_t[old]
            state.xi0 = xi0
            state.anchored = touching
        s, m, w, _ = self.pair_arrays(state)
        old = self._nodal(u, state, s, m, w, state.lam_n, state.lam_t)
        new = self._nodal(u, state, s, m, w, lam_n, lam_t)
        change, scale = np.linalg.norm(new - old), np.linalg.norm(new)
        penetration = float(max(0.0, -ev.gap[ev.active].min(initial=np.inf)))
        state.lam_n, state.lam_t = lam_n, lam_t
        converged = (
            penetration <= self.delta and stick_slip <= self.delta
            and change <= self.settings.multiplier_tol * scale + force_tol
        )
        return SelfAugmentation(bool(converged), penetration, stick_slip, float(change / max(scale, change, 1e-300)))

    def _handover(self, u, state, fresh, touching):
        """Stick anchors carried over to the next master edge.

        A node sliding past the end of its master edge starts a new pair on the
        neighbouring edge. Where such a fresh pair has, for the same node, an anchored
        pair on the edge before (or after) it that no longer touches, the new pair takes
        over that pair's tangential multiplier and its anchor, the material point at
        xi0' on the old edge expressed as a parameter of the new edge's line (distance
        along the old edge from the shared vertex over the new edge's length; exact
        for collinear edges).

        Returns
        -------
        new, old : ndarray of int
            Indices of the fresh pairs and of the pairs they take over from.
        xi0 : ndarray
            The new pairs' anchors (-).
        """
        empty = np.zeros(0, dtype=np.int64)
        candidates = np.flatnonzero(fresh)
        if len(candidates) == 0:
            return empty, empty, np.zeros(0)
        ne, edges = self.ne, self.boundary.edges
        following = next_edges(edges)
        preceding = np.full(ne, -1, dtype=np.int64)
        linked = following >= 0
        preceding[following[linked]] = np.flatnonzero(linked)
        s, m = state.keys[candidates] // ne, state.keys[candidates] % ne
        x = self.reference + u.reshape(-1, 2)
        length = np.linalg.norm(x[edges[:, 1]] - x[edges[:, 0]], axis=1)
        found_new, found_old, found_xi = [], [], []
        for neighbour, before in ((preceding[m], True), (following[m], False)):
            keys = s * ne + neighbour
            where = np.minimum(np.searchsorted(state.keys, keys), len(state.keys) - 1)
            hit = (neighbour >= 0) & (state.keys[where] == keys) & state.anchored[where] & ~touching[where]
            old = where[hit]
            ratio = length[neighbour[hit]] / length[m[hit]]
            # before: the old edge ends where the new one starts; after: it starts where the new one ends
            xi = -(1.0 - state.xi0[old]) * ratio if before else 1.0 + state.xi0[old] * ratio
            found_new.append(candidates[hit])
            found_old.append(old)
            found_xi.append(xi)
        new, old, xi = (np.concatenate(v) for v in (found_new, found_old, found_xi))
        new, first = np.unique(new, return_index=True)  # one predecessor per new pair
        return new, old[first], xi[first]

    def _nodal(self, u, state, s, m, w, lam_n, lam_t):
        """Nodal forces of given multipliers with the gap gradients at ``u`` (N)."""
        pairs = np.flatnonzero((lam_n > 0.0) | (lam_t != 0.0))
        out = np.zeros(u.size)
        if len(pairs) == 0:
            return out
        x = self.reference + u.reshape(-1, 2)
        a, b = self.boundary.edges[m[pairs], 0], self.boundary.edges[m[pairs], 1]
        z = np.column_stack([x[s[pairs]], x[a], x[b]])
        _, _, gn, _ = _gap_derivatives_numpy(z, True, np.zeros(len(pairs)), hessian=False)
        _, _, gt, _ = _gap_derivatives_numpy(z, False, state.xi0[pairs], hessian=False)
        vec = w[pairs, None] * (-lam_n[pairs, None] * gn + lam_t[pairs, None] * gt)
        dofs = np.column_stack([2 * s[pairs], 2 * s[pairs] + 1, 2 * a, 2 * a + 1, 2 * b, 2 * b + 1])
        np.add.at(out, dofs.ravel(), vec.ravel())
        return out

    def commit(self, state):
        """The increment is accepted: slipping pairs take their current point as anchor."""
        ev = state.last
        if self.mu == 0.0 or ev is None or not ev.friction:
            return
        state.xi0 = np.where(ev.slip & state.anchored, ev.xi, state.xi0)

    def level_record(self, state, u):
        """:class:`SelfContactLevel` of the last augmentation's evaluation at ``u``."""
        p = len(self.reference)
        ev = state.last
        if ev is None or len(state.keys) == 0 or not ev.active.any():
            return empty_self_level(p)
        s, m, w, _ = self.pair_arrays(state)
        on = ev.active
        touching = np.zeros(p, dtype=bool)
        touching[s[on]] = True
        ends = self.boundary.edges[m[on]]
        touching[ends[:, 0]] = True
        touching[ends[:, 1]] = True
        penetration = float(max(0.0, -ev.gap[on].min()))
        normal_force = float(np.sum(w[on] * ev.pressure[on]))
        slipping = bool(np.any(on & ev.slip))
        return SelfContactLevel(touching, int(np.count_nonzero(on)), normal_force, penetration, 2 if slipping else 1)


@dataclass
class SelfContactLevel:
    """Self-contact state at one converged level.

    Attributes
    ----------
    touching : ndarray of bool, shape (p,)
        Nodes of an acting pair (the slave node and the master edge's two nodes).
    pairs : int
        Acting (node, edge) pairs.
    normal_force : float
        Sum over acting pairs of weight x pressure (N): twice the force each side
        presses on the other, once per pass, halved by the half weights.
    max_penetration : float
        Largest penetration of an acting pair (mm, >= 0).
    stick : int
        0 no contact, 1 every acting pair sticks (or no friction), 2 some pair slips.
    """

    touching: np.ndarray
    pairs: int
    normal_force: float
    max_penetration: float
    stick: int


def empty_self_level(p):
    return SelfContactLevel(np.zeros(p, dtype=bool), 0, 0.0, 0.0, 0)


def self_contact_term(scene, continuum):
    """Build the self-contact term of one analysis, or decide that none is needed.

    Returns None when ``effects.self_contact`` is 'off', or 'auto' and no candidate
    pair can meet within the displacement bound of the disc contact's broad phase
    (a node at path distance rho from a fully fixed node moves at most 3 rho).
    """
    mode = scene.effects.self_contact
    if mode == "off":
        return None
    t0 = time.perf_counter()
    settings = scene.contact
    boundary = boundary_loops(continuum.nodes, continuum.cells)
    if len(boundary.edges) == 0:
        return None
    radius = scene.cell_radius
    delta = settings.penetration_tol * radius
    behind = BEHIND_CELLS * radius
    if mode == "auto" and not _can_meet(boundary, continuum, delta, behind):
        return None
    term = SelfContactTerm(
        reference=continuum.nodes, boundary=boundary, penalty=settings.penalty * scene.E / radius,
        thickness=scene.thickness, delta=delta, depth=DEPTH_CELLS * radius, step_depth=STEP_DEPTH_CELLS * radius,
        search_radius=SEARCH_CELLS * radius, behind=behind, eps_t_factor=settings.tangential_penalty,
        mu=float(scene.effects.friction), settings=settings,
    )
    term.timings["self_contact_setup"] = time.perf_counter() - t0
    return term


def _can_meet(boundary, continuum, delta, behind):
    """Some candidate (node, edge) pair can meet within the displacement bound.

    A node moves at most its bound, and every point of an edge at most the larger bound
    of its two nodes (displacements are linear along the edge), so a pair whose
    reference distance exceeds the sum (plus the tolerance) can never touch.
    """
    bound = displacement_bound(continuum.nodes, continuum.cells, continuum.fixed)
    nodes = boundary.nodes
    if not np.all(np.isfinite(bound[nodes])):
        return True
    x = continuum.nodes
    # Widen the search radius step by step: on most scenes a close pair already can meet.
    largest = 2.0 * float(bound[nodes].max()) + delta
    radius = min(SEARCH_CELLS * behind / BEHIND_CELLS, largest)
    ne = len(boundary.edges)
    while True:
        keys = candidate_keys(boundary, x, x, radius, delta, behind)
        s, m = keys // ne, keys % ne
        _, dist = _line_gap_and_distance(x, s, boundary.edges[m, 0], boundary.edges[m, 1])
        reach = bound[s] + np.maximum(bound[boundary.edges[m, 0]], bound[boundary.edges[m, 1]]) + delta
        if np.any(dist <= reach):
            return True
        if radius >= largest:
            return False
        radius = min(2.0 * radius, largest)


# -- NumPy twins of the kernels ---------------------------------------------------------------


def _gap_derivatives_numpy(z, normal, xi0, hessian=True):
    """Gap, projection parameter, gradient (m, 6) and Hessian (m, 6, 6) on z = (s, a, b).

    The readable form of :func:`solver.contact._self_contact_kernels._gap_derivatives`:
    c = e^T M r, g = c / L with e = E z, r = R z.
    """
    m = len(z)
    E = np.zeros((m, 2, 6))
    E[:, 0, 2], E[:, 1, 3], E[:, 0, 4], E[:, 1, 5] = -1.0, -1.0, 1.0, 1.0
    R = np.zeros((m, 2, 6))
    R[:, 0, 0] = R[:, 1, 1] = 1.0
    R[:, 0, 2] = R[:, 1, 3] = -(1.0 - xi0)
    R[:, 0, 4] = R[:, 1, 5] = -xi0
    M = np.array([[0.0, -1.0], [1.0, 0.0]]) if normal else np.eye(2)
    e = np.einsum("mkj,mj->mk", E, z)
    r = np.einsum("mkj,mj->mk", R, z)
    length = np.linalg.norm(e, axis=1)
    xi = np.einsum("mk,mk->m", z[:, :2] - z[:, 2:4], e) / length**2
    c = np.einsum("mk,kl,ml->m", e, M, r)
    dc = np.einsum("mki,kl,ml->mi", E, M, r) + np.einsum("mli,kl,mk->mi", R, M, e)
    dl = np.einsum("mki,mk->mi", E, e) / length[:, None]
    g = c / length
    grad = dc / length[:, None] - (c / length**2)[:, None] * dl
    if not hessian:
        return g, xi, grad, None
    unit = e / length[:, None]
    proj = np.eye(2)[None] - np.einsum("mk,ml->mkl", unit, unit)
    d2c = np.einsum("mki,kl,mlj->mij", E, M, R)
    d2c = d2c + np.transpose(d2c, (0, 2, 1))
    d2l = np.einsum("mki,mkl,mlj->mij", E, proj, E) / length[:, None, None]
    outer = np.einsum("mi,mj->mij", dc, dl)
    hess = (
        d2c / length[:, None, None] - (outer + np.transpose(outer, (0, 2, 1))) / (length**2)[:, None, None]
        - (c / length**2)[:, None, None] * d2l
        + (2.0 * c / length**3)[:, None, None] * np.einsum("mi,mj->mij", dl, dl)
    )
    return g, xi, grad, hess


def step_fraction_numpy(x0, x1, pair_node, pair_edge, edges, eligible, cap):
    """Readable NumPy twin of :func:`solver.contact._self_contact_kernels.step_fraction`."""
    a, b = edges[pair_edge, 0], edges[pair_edge, 1]
    g0, _ = _line_gap_and_distance(x0, pair_node, a, b)
    g1, _ = _line_gap_and_distance(x1, pair_node, a, b)
    e1 = x1[b] - x1[a]
    xi1 = np.einsum("ij,ij->i", x1[pair_node] - x1[a], e1) / np.einsum("ij,ij->i", e1, e1)
    deep = eligible & (g0 > -cap) & (g1 < -cap) & (xi1 >= 0.0) & (xi1 <= 1.0)
    return float(np.min((g0[deep] + cap) / (g0[deep] - g1[deep]), initial=1.0))


def _pair_z(x, pair_node, pair_edge, edges):
    a, b = edges[pair_edge, 0], edges[pair_edge, 1]
    z = np.column_stack([x[pair_node], x[a], x[b]])
    dofs = np.column_stack([2 * pair_node, 2 * pair_node + 1, 2 * a, 2 * a + 1, 2 * b, 2 * b + 1])
    return z, dofs


def _emit_numpy(f6, k66, dofs, free_of, force, rows, cols, vals, count):
    """Twin of the kernels' scatter: forces into ``force``, tangents appended as triplets."""
    np.add.at(force, dofs.ravel(), f6.ravel())
    r = free_of[np.repeat(dofs, 6, axis=1)]
    c = free_of[np.tile(dofs, (1, 6))]
    ok = (r >= 0) & (c >= 0)
    n = int(np.count_nonzero(ok))
    rows[count:count + n], cols[count:count + n] = r[ok], c[ok]
    vals[count:count + n] = k66.reshape(-1, 36)[ok]
    return count + n


def normal_self_contact_numpy(
    x, pair_node, pair_edge, edges, free_of, pair_eps, w, lam, mode, eligible,
    force, rows, cols, vals, gap, xi, pressure, active,
):
    """Readable NumPy twin of :func:`solver.contact._self_contact_kernels.normal_self_contact`."""
    z, dofs = _pair_z(x, pair_node, pair_edge, edges)
    g, t, grad, hess = _gap_derivatives_numpy(z, True, np.zeros(len(z)))
    trial = lam - pair_eps * g
    free_on = (trial > 0.0) & eligible & (t >= 0.0) & (t <= 1.0)
    on = np.where(mode == FREE, free_on, mode == FROZEN_ON)
    p = np.where(on, trial, 0.0)
    gap[:], xi[:], pressure[:], active[:] = g, t, p, on
    energy = float(np.sum(-w * lam * lam / (2.0 * pair_eps)) + np.sum((w * p * p / (2.0 * pair_eps))[on]))
    f6 = -(w * p)[:, None] * grad
    k66 = w[:, None, None] * (pair_eps[:, None, None] * np.einsum("mi,mj->mij", grad, grad) - p[:, None, None] * hess)
    count = _emit_numpy(f6[on], k66[on], dofs[on], free_of, force, rows, cols, vals, 0)
    return energy, count


def friction_self_contact_numpy(
    x, pair_node, pair_edge, edges, free_of, pair_eps, w, active, pressure,
    lam_t, xi0, anchored, fmode, mu, eps_t_factor, count,
    force, rows, cols, vals, tau, trial, slip,
):
    """Readable NumPy twin of :func:`solver.contact._self_contact_kernels.friction_self_contact`."""
    z, dofs = _pair_z(x, pair_node, pair_edge, edges)
    _, _, gn, _ = _gap_derivatives_numpy(z, True, np.zeros(len(z)))
    gt, _, gt_grad, ht = _gap_derivatives_numpy(z, False, xi0)
    on = active & anchored
    eps_t = eps_t_factor * pair_eps
    tr = lam_t + eps_t * gt
    limit = mu * np.maximum(pressure, 0.0)
    slipping = np.where(fmode == FREE, np.abs(tr) > limit, fmode == FROZEN_OFF) & on
    sign = np.where(tr >= 0.0, 1.0, -1.0)
    value = np.where(slipping, sign * limit, tr)
    coef = np.where(pressure > 0.0, -sign * mu * pair_eps, 0.0)
    dtau = np.where(slipping[:, None], coef[:, None] * gn, eps_t[:, None] * gt_grad)
    k66 = w[:, None, None] * (np.einsum("mi,mj->mij", gt_grad, dtau) + value[:, None, None] * ht)
    f6 = (w * value)[:, None] * gt_grad
    tau[:], trial[:], slip[:] = np.where(on, value, 0.0), np.where(on, tr, 0.0), slipping
    return _emit_numpy(f6[on], k66[on], dofs[on], free_of, force, rows, cols, vals, count)
