"""Contact of the continuum's boundary with rigid discs: set-up, broad phase, term.

The formulation (``docs/contact.md`` has the derivations and the measurements):

* **Surfaces.** The slave surface is the boundary of the analysed continuum: the cell
  sides that belong to exactly one kept cell, oriented with the material on the left.
  The masters are rigid discs (the scene's obstacles and every mask with s = 1) with
  the closed-form gap g = |x - c| - R and normal n = (x - c)/|x - c|.
* **Closest points.** Every (edge, disc) pair the broad phase keeps has one contact
  point: the point of the straight edge segment closest to the disc centre. Its gap
  is the exact segment-to-circle distance, so a disc of any size, much smaller than an
  edge included, cannot slip through the boundary, and the force of a straight edge
  on a circle is exactly normal to it. A vertex belongs to the edge that starts there.
* **Augmented Lagrangian.** Per pair a multiplier lam >= 0 (MPa, mean pressure over the
  edge) and the penalty eps; active when lam - eps g > 0, with pressure
  p = lam - eps g. The nested Uzawa update lam <- p runs in
  :mod:`solver.stepping.contact_stepping` after each converged Newton solve.
* **Coulomb friction** (mu > 0 only): stick/slip return mapping on the slip measured
  against the disc, with tangential multipliers and anchors
  (:func:`solver.contact._disc_kernels.friction_contact`).

The numba kernels are in :mod:`solver.contact._disc_kernels`; their NumPy twins are
:func:`normal_contact_numpy` and :func:`friction_contact_numpy`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from ..inputs.result import ContactLevel
from . import _disc_kernels as kernels
from ._disc_kernels import FREE, FROZEN_OFF, FROZEN_ON, INTERIOR, OWNED_BY_NEXT, VERTEX

#: Broad phase: largest stretch assumed along any material path (-). A boundary point
#: at path distance rho from a fully fixed node then moves at most (1 + STRETCH) rho.
STRETCH_BOUND = 2.0
#: Set to False to switch the effect pruning off (to measure what it saves): contact
#: 'auto' then builds the term for every disc and pair, without a broad phase. The
#: path stays bitwise the same, with friction too: pairs out of reach only add zeros,
#: and the symmetric solve until a point is anchored is exact, not a pruning.
PRUNE = True
#: No anchor yet.
UNANCHORED = -1


# -- geometry ------------------------------------------------------------------------------


def boundary_edges(cells):
    """Sides of the cells that belong to exactly one cell, material on the left.

    Parameters
    ----------
    cells : ndarray of int, shape (c, 6)
        Counter-clockwise cells (local node indices).

    Returns
    -------
    ndarray of int, shape (ne, 2)
        Start and end node of every boundary edge; the outward normal of the edge
        a -> b is (b - a) rotated by -90 degrees.
    """
    sides = np.stack([cells, np.roll(cells, -1, axis=1)], axis=2).reshape(-1, 2)
    _, inverse, counts = np.unique(np.sort(sides, axis=1), axis=0, return_inverse=True, return_counts=True)
    return sides[counts[inverse.ravel()] == 1]


def next_edges(edges):
    """Index of the boundary edge that starts where each edge ends, shape (ne,).

    In a honeycomb every boundary node starts exactly one boundary edge (two cells that
    share a node share a side), so the map is defined everywhere.
    """
    starting = np.full(edges.max(initial=-1) + 1, -1, dtype=np.int64)
    starting[edges[:, 0]] = np.arange(len(edges))
    return starting[edges[:, 1]]


#: Pairs whose rough gap (``_disc_kernels.pair_gaps``) is within this of a threshold
#: are evaluated exactly (mm): far above the round-off of the two formulas (~1e-13 mm).
CANDIDATE_MARGIN = 1e-9


def segment_gaps(a, b, centres, radii):
    """Smallest gap between segments and circles, pairwise by row.

    Parameters
    ----------
    a, b : ndarray, shape (m, 2)
        Segment ends (mm).
    centres : ndarray, shape (m, 2)
    radii : ndarray, shape (m,)

    Returns
    -------
    ndarray, shape (m,)
        min over the segment of |x - c| - R (mm); negative when they overlap.
    """
    e = b - a
    length2 = np.einsum("ij,ij->i", e, e)
    t = np.einsum("ij,ij->i", centres - a, e) / np.where(length2 > 0.0, length2, 1.0)
    closest = a + np.clip(t, 0.0, 1.0)[:, None] * e
    return np.linalg.norm(closest - centres, axis=1) - radii


def inside_material(nodes, edges, points):
    """Crossing-number test of points against the closed boundary loops.

    Returns
    -------
    ndarray of bool, shape (k,)
    """
    a, b = nodes[edges[:, 0]], nodes[edges[:, 1]]
    px, py = points[:, 0:1], points[:, 1:2]  # (k, 1)
    straddles = (a[:, 1] > py) != (b[:, 1] > py)  # (k, ne)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return np.count_nonzero(straddles & (px < x_cross), axis=1) % 2 == 1


def rest_overlaps(nodes, edges, discs, clearance):
    """Which discs meet the undeformed material: centre inside it, or surface closer than
    ``clearance`` (mm) to its boundary.

    Parameters
    ----------
    nodes : ndarray, shape (p, 2)
    edges : ndarray of int, shape (ne, 2)
    discs : ndarray, shape (k, 3)
    clearance : float

    Returns
    -------
    inside : ndarray of bool, shape (k,)
        The centre lies inside the material.
    gaps : ndarray, shape (k,)
        Smallest gap from the disc's surface to a boundary edge (mm).
    """
    k, ne = len(discs), len(edges)
    if k == 0 or ne == 0:
        return np.zeros(k, dtype=bool), np.full(k, np.inf)
    gaps = segment_gaps(
        np.tile(nodes[edges[:, 0]], (k, 1)), np.tile(nodes[edges[:, 1]], (k, 1)),
        np.repeat(discs[:, :2], ne, axis=0), np.repeat(discs[:, 2], ne),
    ).reshape(k, ne).min(axis=1)
    return inside_material(nodes, edges, discs[:, :2]), gaps


def rest_penetration(nodes, edges, discs, clearance, labels=None):
    """Why the undeformed material already meets a disc, or "" if it does not.

    A disc penetrates at rest when its centre lies inside the material or its surface
    comes closer than ``clearance`` (mm) to the boundary: an analysis must start with
    every contact open, or the active set at zero load would be ambiguous.

    Parameters
    ----------
    nodes : ndarray, shape (p, 2)
    edges : ndarray of int, shape (ne, 2)
    discs : ndarray, shape (k, 3)
    clearance : float
    labels : ndarray of int, shape (k,), optional
        Disc numbers for the message (default 0..k-1).
    """
    if len(discs) == 0 or len(edges) == 0:
        return ""
    inside, gaps = rest_overlaps(nodes, edges, discs, clearance)
    bad = np.flatnonzero(inside | (gaps < clearance))
    if len(bad) == 0:
        return ""
    i = int(bad[0])
    label = i if labels is None else int(labels[i])
    x, y, r = discs[i]
    where = "its centre is inside the material" if inside[i] else f"gap {gaps[i]:.3g} mm"
    return (
        f"disc penetrates material at rest: disc {label} at ({x:.4g}, {y:.4g}) mm, radius {r:.4g} mm, "
        f"{where} (a clearance of {clearance:.3g} mm is required)"
    )


def drop_resting_discs(scene, continuum, discs):
    """Design discs that meet the material at rest, taken out of one analysis.

    With ``contact.rest_overlap: drop`` a design disc that would make the design
    infeasible under the rest rule is left out of the contact problem instead: it
    is given radius 0, so the contact term never simulates it (it stays inactive at
    every level, and never penetrates). Scene obstacles are never dropped: an
    obstacle inside the material still makes the design infeasible.

    Parameters
    ----------
    scene : Scene
    continuum : Continuum
    discs : ndarray, shape (k, 3)
        Scene obstacles first, then the design's discs.

    Returns
    -------
    contact_discs : ndarray, shape (k, 3)
        ``discs`` with the dropped ones at radius 0 (a copy when any is dropped).
    dropped : ndarray of int
        Indices of the dropped discs into ``discs``.
    """
    discs = np.asarray(discs, dtype=float).reshape(-1, 3)
    delta = scene.contact.penetration_tol * scene.cell_radius
    first = len(scene.obstacle_array)
    candidates = np.flatnonzero((np.arange(len(discs)) >= first) & (discs[:, 2] > delta))
    if len(candidates) == 0:
        return discs, np.zeros(0, dtype=np.int64)
    inside, gaps = rest_overlaps(continuum.nodes, boundary_edges(continuum.cells), discs[candidates], delta)
    dropped = candidates[inside | (gaps < delta)]
    if len(dropped) == 0:
        return discs, dropped.astype(np.int64)
    out = discs.copy()
    out[dropped, 2] = 0.0
    return out, dropped.astype(np.int64)


def analysed_design(scene, design, continuum=None):
    """The design as an analysis in ``scene`` simulates it.

    With ``contact.rest_overlap: drop`` the discs that meet the material at rest are
    left out of the analysis (:func:`drop_resting_discs`); the design returned has
    them at f = 0, so that what is shown, exported and fabricated holds exactly the
    discs that were analysed, and re-analysing it under either rest rule traces the
    same path. Discs no larger than the penetration tolerance are never simulated
    (:func:`contact_term`); they are at f = 0 too (:func:`unsimulated_discs`).
    Otherwise, or without a continuum, ``design`` itself.

    Parameters
    ----------
    scene : Scene
    design : Design
    continuum : Continuum, optional
        The design's smoothed continuum, if already built.

    Returns
    -------
    analysed : Design
    dropped : ndarray of int
        Indices into ``design.discs`` of the discs left out.
    """
    none = np.zeros(0, dtype=np.int64)
    if scene.effects.contact == "off" or len(design.discs) == 0:
        return design, none
    design = design.without_discs(unsimulated_discs(scene, design))
    if scene.contact.rest_overlap != "drop":
        return design, none
    if continuum is None:
        from ..geometry.continuum import build_continuum

        continuum, _ = build_continuum(scene, design.masks)
        if continuum is None:
            return design, none
    first = len(scene.obstacle_array)
    _, dropped = drop_resting_discs(scene, continuum, np.vstack([scene.obstacle_array, design.discs]))
    dropped = dropped - first
    return design.without_discs(dropped), dropped


def unsimulated_discs(scene, design):
    """Indices into ``design.discs`` of the discs of radius in (0, delta]: too small for the
    contact to simulate (delta = ``contact.penetration_tol`` x cell radius)."""
    radius = design.discs[:, 2]
    delta = scene.contact.penetration_tol * scene.cell_radius
    return np.flatnonzero((radius > 0.0) & (radius <= delta))


def displacement_bound(nodes, cells, fixed):
    """Bound on how far each node can move over the analysis (mm).

    A node at path distance rho (along cell sides) from a fully fixed node is at most
    STRETCH_BOUND * rho from that node after deformation, so it moves at most
    (1 + STRETCH_BOUND) * rho. Without a fully fixed node the bound is infinite.

    Returns
    -------
    ndarray, shape (p,)
    """
    sources = np.flatnonzero(fixed.all(axis=1))
    if len(sources) == 0:
        return np.full(len(nodes), np.inf)
    sides = np.stack([cells, np.roll(cells, -1, axis=1)], axis=2).reshape(-1, 2)
    sides = np.unique(np.sort(sides, axis=1), axis=0)
    lengths = np.linalg.norm(nodes[sides[:, 1]] - nodes[sides[:, 0]], axis=1)
    n = len(nodes)
    graph = coo_matrix((lengths, (sides[:, 0], sides[:, 1])), shape=(n, n)).tocsr()
    rho = dijkstra(graph, directed=False, indices=sources, min_only=True)
    return (1.0 + STRETCH_BOUND) * rho


def reachable_pairs(nodes, edges, discs, simulated, bound, margin, extent):
    """(edge, disc) pairs the broad phase keeps, disc-major and sorted.

    A pair is kept when the reference gap of the edge to the disc is at most the
    larger displacement bound of its two nodes plus ``margin`` plus the disc's own
    travel ``extent``; the edge that owns the end vertex of a kept edge is kept too.

    Returns
    -------
    pair_edge, pair_disc : ndarray of int, shape (m,)
    """
    ne = len(edges)
    disc_ids = np.flatnonzero(simulated)
    if ne == 0 or len(disc_ids) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    e_idx = np.tile(np.arange(ne), len(disc_ids))
    d_idx = np.repeat(disc_ids, ne)
    gaps = segment_gaps(nodes[edges[e_idx, 0]], nodes[edges[e_idx, 1]], discs[d_idx, :2], discs[d_idx, 2])
    reach = np.maximum(bound[edges[e_idx, 0]], bound[edges[e_idx, 1]]) + margin + extent[d_idx]
    keep = gaps <= reach
    keys = np.union1d(d_idx[keep] * ne + e_idx[keep], d_idx[keep] * ne + next_edges(edges)[e_idx[keep]])
    return keys % ne, keys // ne


# -- data of one analysis -----------------------------------------------------------------------


@dataclass
class DiscMotion:
    """Prescribed rigid translation of the discs with the load factor (tests, benchmarks).

    Attributes
    ----------
    knots : ndarray, shape (j,)
        Increasing load factors.
    offsets : ndarray, shape (j, k, 2)
        Disc-centre offsets (mm) at the knots; linear in between, constant outside.
    """

    knots: np.ndarray
    offsets: np.ndarray

    def at(self, load_factor):
        """Offsets (k, 2) at ``load_factor``."""
        j, k, _ = self.offsets.shape
        flat = self.offsets.reshape(j, 2 * k)
        return np.array([np.interp(load_factor, self.knots, flat[:, i]) for i in range(2 * k)]).reshape(k, 2)

    @property
    def extent(self):
        """Largest offset of each disc (mm), shape (k,)."""
        return np.linalg.norm(self.offsets, axis=2).max(axis=0)


@dataclass
class ContactState:
    """Per-pair history and solver flags of one analysis (copied on snapshot).

    Attributes
    ----------
    lam_n, lam_t : ndarray, shape (m,)
        Normal (>= 0) and tangential multipliers (MPa).
    xi0, theta0 : ndarray, shape (m,)
        Stick anchor: contact point on the edge (-) and on the disc (rad).
    anchor : ndarray of int8, shape (m,)
        Regime the anchor was set in (INTERIOR, VERTEX) or UNANCHORED.
    mode, fmode : ndarray of int8, shape (m,)
        Frozen normal / friction flags (FREE when not frozen).
    frozen : bool
    iterations : int
        Newton iterations of the current solve.
    load_factor : float
        Where the discs are (moving discs only).
    last : Evaluation or None
        The last evaluation (freezing uses it; after an augmentation, the level record).
    """

    lam_n: np.ndarray
    lam_t: np.ndarray
    xi0: np.ndarray
    theta0: np.ndarray
    anchor: np.ndarray
    mode: np.ndarray
    fmode: np.ndarray
    frozen: bool = False
    iterations: int = 0
    load_factor: float = 0.0
    last: object = None

    HISTORY = ("lam_n", "lam_t", "xi0", "theta0", "anchor")

    @classmethod
    def empty(cls, m):
        return cls(
            np.zeros(m), np.zeros(m), np.zeros(m), np.zeros(m), np.full(m, UNANCHORED, dtype=np.int8),
            np.zeros(m, dtype=np.int8), np.zeros(m, dtype=np.int8),
        )

    def copy(self):
        return ContactState(
            *(getattr(self, name).copy() for name in self.HISTORY), self.mode.copy(), self.fmode.copy(),
            self.frozen, self.iterations, self.load_factor, None,
        )


@dataclass
class Evaluation:
    """Per-pair results of one contact evaluation (arrays of shape (m,) unless noted)."""

    energy: float
    force: np.ndarray  #: (ndof,) contact force (N)
    gap: np.ndarray  #: exact segment gap (mm)
    pressure: np.ndarray  #: MPa, 0 where inactive
    normal: np.ndarray  #: (m, 2)
    dist: np.ndarray
    xi: np.ndarray
    regime: np.ndarray
    active: np.ndarray
    tau: np.ndarray  #: tangential traction (MPa)
    trial: np.ndarray
    slip: np.ndarray
    theta: np.ndarray
    grad_t: np.ndarray  #: (m, 4) dg_T/dz
    friction: bool  #: the friction kernel ran


@dataclass
class Augmentation:
    """Outcome of one multiplier update."""

    converged: bool
    penetration: float  #: largest penetration (mm)
    stick_slip: float  #: largest elastic slip of a sticking pair (mm)
    change: float  #: |change of the multipliers' nodal forces| / |their value| (-)


@dataclass(eq=False)
class ContactTerm:
    """Contact of one continuum with its discs; the object Newton talks to.

    Built by :func:`contact_term`; :meth:`bind` attaches the dof layout. Newton calls
    :meth:`add_to` per evaluation and :meth:`iteration` per iteration and reads
    :attr:`symmetric`; :mod:`solver.stepping.contact_stepping` drives the rest.
    """

    reference: np.ndarray  #: (p, 2) reference node positions (mm)
    edges: np.ndarray  #: (ne, 2) boundary edges, material on the left
    discs: np.ndarray  #: (k, 3) every disc of the analysis, in the caller's order
    simulated: np.ndarray  #: (k,) bool: the disc is larger than the penetration tolerance
    penalty: float  #: eps (N/mm^3)
    thickness: float  #: out-of-plane thickness (mm)
    bound: np.ndarray  #: (p,) displacement bound of the broad phase (mm)
    delta: float  #: penetration tolerance (mm)
    eps_t_factor: float  #: tangential over normal penalty
    mu: float  #: Coulomb coefficient
    settings: object  #: the scene's ContactSettings
    motion: DiscMotion = None
    pair_edge: np.ndarray = None  #: (m,) edge of each (edge, disc) pair, disc-major order
    pair_disc: np.ndarray = None  #: (m,)
    pair_eps: np.ndarray = None  #: (m,) penalty (N/mm^3)
    w: np.ndarray = None  #: (m,) reference edge length times thickness (mm^2)
    _contacted: np.ndarray = None  #: discs with at least one pair
    setup_time: float = 0.0
    edge_dofs: np.ndarray = None  #: (ne, 4) set by bind
    edge_slots: np.ndarray = None  #: (ne, 16) set by bind
    next_edge: np.ndarray = None  #: (ne,) boundary edge starting where each ends (bind)
    previous_edge: np.ndarray = None  #: (ne,) boundary edge ending where each starts (bind)
    timings: dict = field(default_factory=dict)
    _symmetric: bool = True
    _friction_ran: bool = False
    _zeros: tuple = None  #: shared read-only friction results of evaluations without friction

    # -- set-up -----------------------------------------------------------------------------
    def set_pairs(self, pair_edge, pair_disc):
        """Contact points of the given (edge, disc) pairs."""
        ends = self.reference[self.edges[pair_edge]]
        self.pair_edge = np.asarray(pair_edge, dtype=np.int64)
        self.pair_disc = np.asarray(pair_disc, dtype=np.int64)
        self.pair_eps = np.full(len(pair_edge), float(self.penalty))
        self.w = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1) * self.thickness
        self._contacted = np.unique(self.pair_disc)

    def bind(self, layout, timings=None):
        """Attach the dof layout (slot map of the edge blocks) and a timings dict."""
        a, b = self.edges[:, 0], self.edges[:, 1]
        self.edge_dofs = np.column_stack([2 * a, 2 * a + 1, 2 * b, 2 * b + 1]).astype(np.int64)
        self.edge_slots = edge_slot_map(layout, self.edge_dofs)
        self.next_edge = next_edges(self.edges)
        self.previous_edge = np.empty_like(self.next_edge)
        self.previous_edge[self.next_edge] = np.arange(len(self.edges))
        if timings is not None:
            self.timings = timings
        return self

    @property
    def npairs(self):
        return len(self.pair_edge)

    def initial_state(self):
        return ContactState.empty(self.npairs)

    def widen(self, state):
        """Take every (edge, disc) pair from now on (the broad-phase bound was exceeded).

        Returns
        -------
        state : ContactState
            ``state`` carried over to the new pairs (the added pairs start open).
        where : ndarray of int, shape (m_old,)
            New index of every old pair.
        """
        ne = len(self.edges)
        old_keys = self.pair_disc * ne + self.pair_edge
        self.bound = np.full(len(self.reference), np.inf)
        self.set_pairs(*reachable_pairs(
            self.reference, self.edges, self.discs, self.simulated, self.bound, 0.0, np.zeros(len(self.discs))
        ))
        new = self.initial_state()
        where = np.searchsorted(self.pair_disc * ne + self.pair_edge, old_keys)
        for name in ContactState.HISTORY:
            getattr(new, name)[where] = getattr(state, name)
        return new, where

    def discs_at(self, load_factor):
        """Disc array (k, 3) at ``load_factor`` (moved if a motion is prescribed)."""
        if self.motion is None:
            return self.discs
        moved = self.discs.copy()
        moved[:, :2] += self.motion.at(load_factor)
        return moved

    # -- the Newton interface -----------------------------------------------------------------
    @property
    def symmetric(self):
        """False while friction forces are present (the tangent is then unsymmetric)."""
        return self._symmetric

    def prepare(self, state, load_factor):
        """Start a Newton solve at ``load_factor``: unfreeze, decide the symmetry."""
        state.load_factor = float(load_factor)
        state.iterations = 0
        state.frozen = False
        state.mode[:] = FREE
        state.fmode[:] = FREE
        # Friction acts only at anchored pairs; without any the tangent is symmetric.
        anchored = bool(np.any(state.anchor != UNANCHORED))
        self._symmetric = not (self.mu > 0.0 and anchored)

    def add_to(self, data, u, state):
        """Add the contact tangent to ``data`` in place.

        Returns
        -------
        energy : float
            Contact energy (N mm).
        force : ndarray, shape (ndof,)
            Contact force: gradient of the energy, plus friction (N).
        """
        ev = self.evaluate(u, state, data)
        state.last = ev
        return ev.energy, ev.force

    def iteration(self, state):
        """Count a Newton iteration; freeze the active set after ``freeze_after``."""
        count_and_freeze(state, self.settings.freeze_after)

    def effects_ran(self):
        return {"contact": True, "friction": self._friction_ran}

    # -- evaluation ------------------------------------------------------------------------------
    def evaluate(self, u, state, data=None, free=False, use_numba=True):
        """Contact force, tangent (added to ``data``) and per-pair results at ``u``.

        ``free`` ignores the frozen flags (the re-check of a frozen solve).
        """
        x = self.reference + u.reshape(-1, 2)
        discs = self.discs_at(state.load_factor)
        m = self.npairs
        mode = np.zeros(m, dtype=np.int8) if free else state.mode
        fmode = np.zeros(m, dtype=np.int8) if free else state.fmode
        if data is None:
            data = np.zeros(int(self.edge_slots.max(initial=-1)) + 1)
        force = np.zeros(u.size)
        gap, pressure, dist, xi = np.empty(m), np.empty(m), np.empty(m), np.empty(m)
        normal, regime, active = np.empty((m, 2)), np.empty(m, dtype=np.int8), np.empty(m, dtype=bool)
        normal_kernel = kernels.normal_contact if use_numba else normal_contact_numpy
        energy = normal_kernel(
            x, discs, self.edges, self.edge_dofs, self.edge_slots, self.pair_edge, self.pair_disc,
            self.pair_eps, self.w, state.lam_n, mode, force, data, gap, pressure, normal, dist, xi,
            regime, active,
        )
        # A disc centre inside the material is a state past a tunnelling: inadmissible,
        # so that Newton's line search shortens the step (as for an inverted element).
        inside = np.zeros(len(self._contacted), dtype=bool)
        inside_kernel = kernels.centres_inside if use_numba else centres_inside_numpy
        inside_kernel(x, self.edges, discs, self._contacted, inside)
        if inside.any():
            energy = np.inf
        run_friction = self.mu > 0.0 and bool(np.any(active & (state.anchor == regime)))
        tau, trial, theta, grad_t, slip = self._no_friction(m)
        if run_friction:
            tau, trial, theta, grad_t = np.zeros(m), np.zeros(m), np.zeros(m), np.zeros((m, 4))
            slip = np.zeros(m, dtype=bool)
            t0 = time.perf_counter()
            friction_kernel = kernels.friction_contact if use_numba else friction_contact_numpy
            friction_kernel(
                x, discs, self.edges, self.edge_dofs, self.edge_slots, self.pair_edge, self.pair_disc,
                self.pair_eps, self.w, active, pressure, normal, dist, xi, regime, gap,
                state.lam_t, state.xi0, state.theta0, state.anchor, fmode, self.mu, self.eps_t_factor,
                force, data, tau, trial, slip, theta, grad_t,
            )
            self._friction_ran = True
            self.timings["friction"] = self.timings.get("friction", 0.0) + time.perf_counter() - t0
        return Evaluation(
            float(energy), force, gap, pressure, normal, dist, xi, regime, active, tau, trial, slip,
            theta, grad_t, run_friction,
        )

    def _no_friction(self, m):
        """Read-only zero friction results (tau, trial, theta, grad_t, slip) for ``m`` pairs.

        Shared by every evaluation without friction: allocating and zeroing them anew
        cost more than the normal contact kernel on designs with many far pairs.
        """
        zeros = self._zeros
        if zeros is None or len(zeros[0]) != m:
            zeros = (np.zeros(m), np.zeros(m), np.zeros(m), np.zeros((m, 4)), np.zeros(m, dtype=bool))
            for array in zeros:
                array.flags.writeable = False
            self._zeros = zeros
        return zeros

    def _pair_vectors(self, ev, lam_n, lam_t, pairs):
        """Nodal force of multipliers on the four edge dofs of ``pairs``, shape (j, 4) (N)."""
        xi = ev.xi[pairs]
        shape = np.column_stack([1.0 - xi, 1.0 - xi, xi, xi])
        nq = shape * np.tile(ev.normal[pairs], (1, 2))  # dg/dz
        return self.w[pairs, None] * (-lam_n[pairs, None] * nq + lam_t[pairs, None] * ev.grad_t[pairs])

    def _nodal(self, vectors, pairs, ndof):
        """Sum per-pair (j, 4) vectors of ``pairs`` onto the dofs, shape (ndof,)."""
        dofs = self.edge_dofs[self.pair_edge[pairs]]
        return np.bincount(dofs.ravel(), weights=vectors.ravel(), minlength=ndof)

    # -- augmentation and checks ----------------------------------------------------------------
    def recheck(self, u, state):
        """Pairs whose frozen flag is wrong at ``u`` by more than the tolerance band.

        A frozen-active pair may pull by up to eps * delta and a frozen-open pair may
        penetrate by up to delta before it counts as a flip (the tolerances allow that
        much anyway); stick/slip flags get the same band on the tangential traction.

        Returns
        -------
        int
            Number of flips (0 when the frozen solution is a true solution).
        """
        if not state.frozen:
            return 0
        ev = self.evaluate(u, state, free=True)
        band = self.pair_eps * self.delta
        trial = state.lam_n - self.pair_eps * ev.gap
        owned = ev.regime != OWNED_BY_NEXT
        flips = np.count_nonzero(owned & (state.mode == FROZEN_ON) & (trial < -band))
        flips += np.count_nonzero(owned & (state.mode == FROZEN_OFF) & (trial > band))
        if ev.friction:
            both = ev.active & (state.anchor == ev.regime) & (state.mode == FROZEN_ON)
            limit = self.mu * np.maximum(ev.pressure, 0.0)
            band_t = self.eps_t_factor * band
            flips += np.count_nonzero(both & (state.fmode == FROZEN_ON) & (np.abs(ev.trial) > limit + band_t))
            flips += np.count_nonzero(both & (state.fmode == FROZEN_OFF) & (np.abs(ev.trial) < limit - band_t))
        return int(flips)

    def augment(self, u, state, force_tol, start=None):
        """Uzawa update of the multipliers at the converged ``u``; convergence check.

        The evaluation uses the flags Newton converged with, so the recorded contact
        forces are the ones in equilibrium with the elastic and applied forces.

        Parameters
        ----------
        u : ndarray, shape (ndof,)
        state : ContactState
            Updated in place (multipliers, anchors); ``state.last`` keeps the evaluation.
        force_tol : float
            Absolute floor of the multiplier-force change (N).
        start : (ndarray, float), optional
            Displacement and load factor at the start of the increment: a pair that
            starts touching is anchored where it touched on the way from there.
        """
        ev = self.evaluate(u, state)
        state.last = ev
        lam_n = np.where(ev.active, np.maximum(ev.pressure, 0.0), 0.0)
        lam_t, stick_slip = state.lam_t, 0.0
        if self.mu > 0.0:
            lam_t, stick_slip = self._friction_update(ev, state, u, start)
        # Only pairs that carry a multiplier, before or after, contribute.
        pairs = np.flatnonzero((lam_n > 0.0) | (state.lam_n > 0.0) | (lam_t != 0.0) | (state.lam_t != 0.0))
        old = self._pair_vectors(ev, state.lam_n, state.lam_t, pairs)
        new = self._pair_vectors(ev, lam_n, lam_t, pairs)
        change = np.linalg.norm(self._nodal(new - old, pairs, u.size))
        scale = np.linalg.norm(self._nodal(new, pairs, u.size))
        penetration = float(max(0.0, -ev.gap.min(initial=np.inf)))
        state.lam_n, state.lam_t = lam_n, lam_t
        converged = (
            penetration <= self.delta
            and stick_slip <= self.delta
            and change <= self.settings.multiplier_tol * scale + force_tol
        )
        return Augmentation(bool(converged), penetration, stick_slip, float(change / max(scale, change, 1e-300)))

    def _friction_update(self, ev, state, u, start=None):
        """Augmentation of the tangential multipliers (in ``state``); anchors stay put.

        Stick takes lam_t <- trial, slip lam_t <- mu p sign(trial). Anchors are the
        history of the last converged level, so the trial always measures the slip of
        the whole increment (:meth:`commit` moves the anchors of slipping pairs once
        the increment is accepted). A pair that starts touching takes over the traction
        and the anchor of the pair the contact point came from (the same pair in its
        other regime, or the previous or next edge for the same disc), mapped so that
        the slip measure is continuous across the vertex; otherwise it is anchored
        where it first touched on the way from ``start``, with lam_t = 0.

        Returns
        -------
        lam_t : ndarray, shape (m,)
        stick_slip : float
            Largest elastic slip |trial - lam_t| / eps_t of a sticking pair (mm).
        """
        touching = ev.active & (ev.pressure > 0.0)
        kept = touching & (state.anchor == ev.regime)
        stick = kept & ~ev.slip
        eps_t = self.eps_t_factor * self.pair_eps
        stick_slip = float((np.abs(ev.trial - state.lam_t) / eps_t)[stick].max(initial=0.0))
        lam_t = np.where(kept, ev.tau, 0.0)
        theta_now = np.arctan2(ev.normal[:, 1], ev.normal[:, 0])
        xi0, theta0 = state.xi0.copy(), state.theta0.copy()
        new = np.flatnonzero(touching & ~kept)
        # Contact began during the increment: anchor where the pair first touched (its
        # gap interpolated along the increment), so that only the relative motion since
        # then decides between stick and slip.
        xi0[new], theta0[new] = ev.xi[new], theta_now[new]
        if start is not None and len(new):
            xi_touch, theta_touch, regime_touch = self._touch_points(new, start, u, state.load_factor, ev.gap[new])
            same = regime_touch == ev.regime[new]
            xi0[new[same]], theta0[new[same]] = xi_touch[same], theta_touch[same]
        if len(new):
            self._take_over(new, ev, state, u, kept, lam_t, xi0, theta0)
        state.xi0, state.theta0 = xi0, theta0
        state.anchor = np.where(touching, ev.regime, UNANCHORED).astype(np.int8)
        return lam_t, stick_slip

    def commit(self, state):
        """The increment is accepted: slipping pairs take their current point as anchor."""
        ev = state.last
        if self.mu == 0.0 or ev is None or not ev.friction:
            return
        slipped = ev.slip & (state.anchor == ev.regime)
        state.xi0 = np.where(slipped, ev.xi, state.xi0)
        state.theta0 = np.where(slipped, np.arctan2(ev.normal[:, 1], ev.normal[:, 0]), state.theta0)

    def _take_over(self, new, ev, state, u, kept, lam_t, xi0, theta0):
        """Carry traction and anchor over to pairs the contact point moved onto (in place)."""
        ne = len(self.edges)
        x = self.reference + u.reshape(-1, 2)
        length = np.linalg.norm(x[self.edges[:, 1]] - x[self.edges[:, 0]], axis=1)
        keys = self.pair_disc * ne + self.pair_edge
        donor_ok = (state.anchor != UNANCHORED) & ~kept  # anchored last time, lost it now
        for q in new:
            e, disc, radius = self.pair_edge[q], self.pair_disc[q], self.discs[self.pair_disc[q], 2]
            sigma = -1.0  # t . e^ for a disc outside the edge (t = -e^)
            options = []
            if donor_ok[q]:  # same pair, the other regime
                if state.anchor[q] == INTERIOR and ev.regime[q] == VERTEX:
                    options.append((q, 0.0, state.theta0[q] - sigma * length[e] * state.xi0[q] / radius))
                elif state.anchor[q] == VERTEX and ev.regime[q] == INTERIOR:
                    options.append((q, 0.0, state.theta0[q]))
            for edge, forward in ((self.previous_edge[e], True), (self.next_edge[e], False)):
                j = np.searchsorted(keys, disc * ne + edge)
                if j >= len(keys) or keys[j] != disc * ne + edge or not donor_ok[j]:
                    continue
                if forward and state.anchor[j] == INTERIOR:  # from the end of the previous edge
                    shift = (state.xi0[j] - 1.0) * length[edge]  # anchor before this edge's start
                    if ev.regime[q] == VERTEX:
                        options.append((j, 0.0, state.theta0[j] - sigma * shift / radius))
                    else:
                        options.append((j, shift / length[e], state.theta0[j]))
                elif not forward and ev.regime[q] == INTERIOR:  # back from the next edge
                    beyond = state.xi0[j] * length[edge] if state.anchor[j] == INTERIOR else 0.0
                    options.append((j, 1.0 + beyond / length[e], state.theta0[j]))
            if options:
                j, xi0[q], theta0[q] = options[0]
                lam_t[q] = state.lam_t[j]

    # -- history and increment checks -------------------------------------------------------------
    def level_record(self, state):
        """:class:`~solver.inputs.result.ContactLevel` of the last augmentation's evaluation."""
        k = len(self.discs)
        ev = state.last
        if ev is None or self.npairs == 0:
            return empty_level(k)
        on = np.flatnonzero(ev.active)
        disc = self.pair_disc[on]
        active = np.bincount(disc, minlength=k) > 0
        vectors = self._pair_vectors(ev, ev.pressure, ev.tau, on)  # on the discs (the material: minus)
        force = np.column_stack([
            np.bincount(disc, weights=vectors[:, 0] + vectors[:, 2], minlength=k),
            np.bincount(disc, weights=vectors[:, 1] + vectors[:, 3], minlength=k),
        ])
        stick = np.where(active, 2, 0).astype(np.int8)
        if self.mu > 0.0:
            slipping = np.bincount(self.pair_disc[ev.active & ev.slip], minlength=k) > 0
            stick[active & ~slipping] = 1
        penetration = float(max(0.0, -ev.gap.min(initial=np.inf)))
        return ContactLevel(active, force, penetration, stick)

    def _touch_points(self, pairs, start, u1, lf1, gap1):
        """Closest points of ``pairs`` when their gap closed during the increment.

        The configuration moves linearly from ``start`` = (u0, lf0) to (u1, lf1); the
        touching time is where the pair's gap, interpolated linearly between its start
        value and ``gap1``, reaches zero.

        Returns
        -------
        xi, theta : ndarray, shape (j,)
            Edge parameter (-) and angle on the disc (rad).
        regime : ndarray of int8, shape (j,)
        """
        u0, lf0 = start
        e, d = self.edges[self.pair_edge[pairs]], self.pair_disc[pairs]
        x0, x1 = self.reference + u0.reshape(-1, 2), self.reference + u1.reshape(-1, 2)
        c0, c1 = self.discs_at(lf0)[d], self.discs_at(lf1)[d]
        gap0 = segment_gaps(x0[e[:, 0]], x0[e[:, 1]], c0[:, :2], c0[:, 2])
        t = np.where(gap0 > 0.0, gap0 / np.maximum(gap0 - np.minimum(gap1, 0.0), 1e-300), 0.0)
        t = np.clip(t, 0.0, 1.0)[:, None]
        a = x0[e[:, 0]] + t * (x1[e[:, 0]] - x0[e[:, 0]])
        b = x0[e[:, 1]] + t * (x1[e[:, 1]] - x0[e[:, 1]])
        c = c0[:, :2] + t * (c1[:, :2] - c0[:, :2])
        xi, regime = _closest_numpy(a, b, c)
        r = a + xi[:, None] * (b - a) - c
        return xi, np.arctan2(r[:, 1], r[:, 0]), regime

    def disc_gaps(self, u, load_factor):
        """Smallest exact gap of each disc to the edges of its pairs (mm), shape (k,)."""
        x = self.reference + u.reshape(-1, 2)
        discs = self.discs_at(load_factor)
        gaps = np.full(len(self.discs), np.inf)
        if self.npairs:
            # The pairs within the margin of their disc's smallest gap hold the minimum.
            rough = self._rough_gaps(x, discs)
            least = np.full(len(self.discs), np.inf)
            np.minimum.at(least, self.pair_disc, rough)
            pairs = np.flatnonzero(rough <= least[self.pair_disc] + CANDIDATE_MARGIN)
            e, d = self.edges[self.pair_edge[pairs]], self.pair_disc[pairs]
            np.minimum.at(gaps, d, segment_gaps(x[e[:, 0]], x[e[:, 1]], discs[d, :2], discs[d, 2]))
        return gaps

    def _rough_gaps(self, x, discs):
        """Gaps of all pairs at node positions ``x`` (p, 2) to within round-off (mm), shape (m,)."""
        rough = np.empty(self.npairs)
        kernels.pair_gaps(x, self.edges, self.pair_edge, self.pair_disc, discs, rough)
        return rough

    def swept(self, u0, u1, lf0, lf1, touching):
        """Discs that the boundary met during an increment although the end state hides it.

        The boundary is taken to move linearly from ``u0`` to ``u1`` (and the discs
        from their place at ``lf0`` to that at ``lf1``). Two things are caught that the
        end state alone does not show:

        * a disc that entered the material or passed through a member (its centre
          crossed an edge), as a disc smaller than one increment's motion can;
        * a disc that was penetrated by more than the tolerance during the increment
          but is open again at its end (a graze between two levels).

        Discs ``touching`` at the end are left to the onset logic, unless their centre
        ends inside the material: the linear sweep of a rotating edge can cross the
        centre of a small disc that in fact stayed in contact on the outside.

        Returns
        -------
        ndarray, shape (k,)
            Per disc, the fraction of the increment at which the sweep first touched
            it; inf for discs the sweep did not catch.
        """
        fractions = np.full(len(self.discs), np.inf)
        if self.npairs == 0:
            return fractions
        x0, x1 = self.reference + u0.reshape(-1, 2), self.reference + u1.reshape(-1, 2)
        discs0, discs1 = self.discs_at(lf0), self.discs_at(lf1)
        # Every point of the swept edge stays within its motion of its end position, so
        # only pairs whose end gap is smaller than that motion can have been met.
        node_motion = np.linalg.norm(x1 - x0, axis=1)
        disc_motion = np.linalg.norm(discs1[:, :2] - discs0[:, :2], axis=1)
        edge_motion = np.maximum(node_motion[self.edges[:, 0]], node_motion[self.edges[:, 1]])
        rough = self._rough_gaps(x1, discs1)
        pairs = np.flatnonzero(rough <= edge_motion[self.pair_edge] + disc_motion[self.pair_disc] + CANDIDATE_MARGIN)
        end, d = self.edges[self.pair_edge[pairs]], self.pair_disc[pairs]
        motion = edge_motion[self.pair_edge[pairs]] + disc_motion[d]
        end_gap = segment_gaps(x1[end[:, 0]], x1[end[:, 1]], discs1[d, :2], discs1[d, 2])
        near = pairs[end_gap <= motion]
        if len(near) == 0:
            return fractions
        e, d = self.edges[self.pair_edge[near]], self.pair_disc[near]
        radius = self.discs[d, 2]
        c0, c1 = discs0[d, :2], discs1[d, :2]
        q0, q1 = x0[e[:, 1]] - x0[e[:, 0]], x1[e[:, 1]] - x1[e[:, 0]]  # edge vectors
        p0, p1 = c0 - x0[e[:, 0]], c1 - x1[e[:, 0]]  # centre relative to the edge start
        dq, dp = q1 - q0, p1 - p0
        # cross(q(t), p(t)) < 0 with the centre outside the edge (the material is on its left).
        a2, a1, a0 = _cross(dq, dp), _cross(q0, dp) + _cross(dq, p0), _cross(q0, p0)
        length = np.linalg.norm(q0, axis=1)
        crossed = _within_segment(_first_root(a2, a1, a0), q0, dq, p0, dp) & (a0 < 0.0)
        # Line distance below R - delta somewhere on the segment, or a vertex inside R - delta.
        deep = self.delta
        line_hit = np.zeros(len(d), dtype=bool)
        for t in _critical_times(a2, a1):
            a_t = a2 * t * t + a1 * t + a0  # = -(distance of the centre to the line) x length
            close = (a_t + (radius - deep) * length > 0.0) & (a_t < 0.0)
            line_hit |= close & _within_segment(t, q0, dq, p0, dp) & (a0 < 0.0)
        r0, dr = -p0, -dp  # vertex a relative to the centre
        t_v = np.clip(-np.einsum("ij,ij->i", r0, dr) / np.maximum(np.einsum("ij,ij->i", dr, dr), 1e-300), 0.0, 1.0)
        vertex_hit = np.linalg.norm(r0 + t_v[:, None] * dr, axis=1) < radius - deep
        caught = crossed | line_hit | vertex_hit
        if not caught.any():
            return fractions
        suspects = np.unique(d[caught])
        swallowed = inside_material(x1, self.edges, self.discs_at(lf1)[suspects, :2])
        caught &= ~np.isin(d, suspects[touching[suspects] & ~swallowed])
        # When the sweep first came within R: of the edge line, or of the vertex.
        t_line = _first_root(a2, a1, a0 + radius * length)
        t_line = np.where(_within_segment(t_line, q0, dq, p0, dp), t_line, np.inf)
        t_vertex = _first_root(*_distance_squared_coefficients(r0, dr, radius))
        t_touch = np.minimum(np.minimum(t_line, t_vertex), 1.0)
        np.minimum.at(fractions, d[caught], t_touch[caught])
        return fractions

    def outside_bound(self, u):
        """True if a boundary node moved farther than the broad phase assumed."""
        nodes = np.unique(self.edges)
        moved = np.linalg.norm(u.reshape(-1, 2)[nodes], axis=1)
        return bool(np.any(moved > self.bound[nodes]))


def empty_level(k):
    """Contact record of a level without contact (e.g. the undeformed one)."""
    return ContactLevel(np.zeros(k, dtype=bool), np.zeros((k, 2)), 0.0, np.zeros(k, dtype=np.int8))


def edge_slot_map(layout, edge_dofs):
    """Positions in ``csr.data`` of the 4 x 4 block of every edge, shape (ne, 16).

    The two nodes of a boundary edge belong to one cell, so every entry between free
    dofs already exists in the layout's pattern; entries with a fixed dof get -1.
    """
    nfree = layout.nfree
    rows = np.repeat(np.arange(nfree, dtype=np.int64), np.diff(layout.indptr))
    keys = rows * nfree + layout.indices  # sorted: CSR rows, sorted columns
    local = layout.global_to_free[edge_dofs]  # (ne, 4)
    r, c = np.repeat(local, 4, axis=1), np.tile(local, (1, 4))
    valid = (r >= 0) & (c >= 0)
    wanted = np.where(valid, r * nfree + c, 0)
    slots = np.minimum(np.searchsorted(keys, wanted), max(len(keys) - 1, 0))
    if np.any(valid & (keys[slots] != wanted)):
        raise ValueError("a boundary-edge block is missing from the tangent pattern")
    return np.where(valid, slots, -1).astype(np.int64)


def _cross(a, b):
    return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]


def _within_segment(t, q0, dq, p0, dp):
    """The centre projects inside the edge at (finite) times t of the linear sweep."""
    ok = np.isfinite(t)
    tt = np.where(ok, t, 0.0)[:, None]
    q, p = q0 + tt * dq, p0 + tt * dp
    s = np.einsum("ij,ij->i", p, q) / np.maximum(np.einsum("ij,ij->i", q, q), 1e-300)
    return ok & (s >= 0.0) & (s <= 1.0)


def _critical_times(a2, a1):
    """Where a2 t^2 + a1 t + a0 takes its extremes on [0, 1]: the ends and the apex."""
    with np.errstate(divide="ignore", invalid="ignore"):
        apex = np.where(np.abs(a2) > 0.0, np.clip(-a1 / (2.0 * a2), 0.0, 1.0), 0.0)
    return [np.zeros_like(a1), np.ones_like(a1), apex]


def _distance_squared_coefficients(r0, dr, radius):
    """|r0 + t dr|^2 - R^2 as coefficients (a2, a1, a0)."""
    return (np.einsum("ij,ij->i", dr, dr), 2.0 * np.einsum("ij,ij->i", r0, dr),
            np.einsum("ij,ij->i", r0, r0) - radius * radius)


def _first_root(a2, a1, a0):
    """Smallest root in [0, 1] of a2 t^2 + a1 t + a0 per row, inf where there is none."""
    return np.minimum(*_unit_roots(a2, a1, a0))


def _unit_roots(a2, a1, a0):
    """Both roots in [0, 1] of a2 t^2 + a1 t + a0 per row (inf where there is none)."""
    scale = np.abs(a2) + np.abs(a1) + np.abs(a0) + 1e-300
    quadratic = np.abs(a2) > 1e-12 * scale
    disc = a1 * a1 - 4.0 * a2 * a0
    root = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = np.where(quadratic, (-a1 - root) / (2.0 * a2), -a0 / a1)
        r2 = np.where(quadratic, (-a1 + root) / (2.0 * a2), np.inf)
    real = ~quadratic | (disc >= 0.0)
    return [np.where(real & np.isfinite(r) & (r >= 0.0) & (r <= 1.0), r, np.inf) for r in (r1, r2)]


def contact_term(scene, continuum, discs, f_ext, motion=None):
    """Build the contact term of one analysis, or decide that none is needed.

    Parameters
    ----------
    scene : Scene
        ``effects.contact``, ``effects.friction`` and the ``contact`` settings are used.
    continuum : Continuum
    discs : ndarray, shape (k, 3)
        Every disc (scene obstacles, then the design's): x, y, radius (mm).
    f_ext : ndarray, shape (ndof,)
        Not needed by the geometric broad phase (kept for the analysis interface).
    motion : DiscMotion, optional
        Prescribed disc translation with the load factor.

    Returns
    -------
    term : ContactTerm or None
        None when contact is 'auto' and no disc can be reached, or the design is
        infeasible.
    reason : str
        "disc penetrates material at rest: ..." when a disc overlaps the material
        before load (the design is infeasible), else "".
    """
    del f_ext  # the bound is geometric (docs/contact.md, "Broad phase")
    t0 = time.perf_counter()
    settings = scene.contact
    discs = np.asarray(discs, dtype=float).reshape(-1, 3)
    delta = settings.penetration_tol * scene.cell_radius
    edges = boundary_edges(continuum.cells)
    # A disc no larger than the penetration tolerance cannot be told from no disc.
    simulated = discs[:, 2] > delta
    labels = np.flatnonzero(simulated)
    reason = rest_penetration(continuum.nodes, edges, discs[simulated], delta, labels)
    if reason:
        return None, reason
    bound = displacement_bound(continuum.nodes, continuum.cells, continuum.fixed)
    if not PRUNE:
        bound = np.full(len(continuum.nodes), np.inf)
    extent = motion.extent if motion is not None else np.zeros(len(discs))
    pairs = reachable_pairs(
        continuum.nodes, edges, discs, simulated, bound, settings.reach_margin * scene.cell_radius, extent
    )
    if len(pairs[0]) == 0 and scene.effects.contact == "auto" and PRUNE:
        return None, ""
    term = ContactTerm(
        reference=continuum.nodes, edges=edges, discs=discs, simulated=simulated,
        penalty=settings.penalty * scene.E / scene.cell_radius, thickness=scene.thickness,
        bound=bound, delta=delta, eps_t_factor=settings.tangential_penalty,
        mu=float(scene.effects.friction), settings=settings, motion=motion,
    )
    term.set_pairs(*pairs)
    term.setup_time = time.perf_counter() - t0
    return term, ""


def idle_contact_term(scene, continuum, discs):
    """A disc-contact term with no pair, so that the contact load stepping can run for
    another contact term (self-contact) when no disc can be reached or contact is off.

    It adds exact zeros, never widens (infinite bound) and records every disc open.
    """
    settings = scene.contact
    discs = np.asarray(discs, dtype=float).reshape(-1, 3)
    term = ContactTerm(
        reference=continuum.nodes, edges=boundary_edges(continuum.cells), discs=discs,
        simulated=np.zeros(len(discs), dtype=bool), penalty=settings.penalty * scene.E / scene.cell_radius,
        thickness=scene.thickness, bound=np.full(len(continuum.nodes), np.inf),
        delta=settings.penetration_tol * scene.cell_radius, eps_t_factor=settings.tangential_penalty,
        mu=0.0, settings=settings,
    )
    term.set_pairs(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
    return term


# -- NumPy twins of the kernels ------------------------------------------------------------------


def _closest_numpy(a, b, c):
    """Closest-point parameter (m,) and regime (m,) of segments a -> b to points c."""
    e = b - a
    length2 = np.einsum("ij,ij->i", e, e)
    t = np.einsum("ij,ij->i", c - a, e) / np.where(length2 > 0.0, length2, 1.0)
    t = np.where(length2 > 0.0, t, 0.0)
    regime = np.where(t >= 1.0, OWNED_BY_NEXT, np.where(t <= 0.0, VERTEX, INTERIOR)).astype(np.int8)
    return np.clip(t, 0.0, 1.0), regime


def normal_contact_numpy(
    x, discs, edges, edge_dofs, edge_slots, pair_edge, pair_disc, pair_eps, w, lam, mode,
    force, data, gap, pressure, normal, dist, xi, regime, active,
):
    """Readable NumPy twin of :func:`solver.contact._disc_kernels.normal_contact` (same outputs)."""
    a, b = x[edges[pair_edge, 0]], x[edges[pair_edge, 1]]
    c, radius = discs[pair_disc, :2], discs[pair_disc, 2]
    t, where = _closest_numpy(a, b, c)
    e = b - a
    length = np.linalg.norm(e, axis=1)
    unit = np.where(length[:, None] > 0.0, e / np.where(length > 0.0, length, 1.0)[:, None], [1.0, 0.0])
    r_vec = a + t[:, None] * e - c
    r = np.linalg.norm(r_vec, axis=1)
    tiny = 1e-14 * (radius + length)
    fallback = np.column_stack([-unit[:, 1], unit[:, 0]])  # minus the outward normal
    n = np.where((r > tiny)[:, None], r_vec / np.where(r > tiny, r, 1.0)[:, None], fallback)
    g = r - radius
    trial = lam - pair_eps * g
    on = np.where(mode == FREE, trial > 0.0, mode == FROZEN_ON) & (where != OWNED_BY_NEXT)
    p = np.where(on, trial, 0.0)
    gap[:], dist[:], xi[:], regime[:], active[:], pressure[:] = g, r, t, where, on, p
    normal[:] = n
    energy = np.sum(w * (p * p - lam * lam) / (2.0 * pair_eps))
    shape = np.column_stack([1.0 - t, t])  # (m, 2)
    nq = (shape[:, :, None] * n[:, None, :]).reshape(-1, 4)  # dg/dz
    f4 = -(w * p)[:, None] * nq
    k44 = (w * pair_eps)[:, None, None] * np.einsum("mi,mj->mij", nq, nq)
    rr = np.maximum(r, tiny)
    nn = np.einsum("mi,mj->mij", n, n)
    vertex = np.zeros((len(t), 4, 4))
    vertex[:, :2, :2] = (np.eye(2) - nn) / rr[:, None, None]
    A = (shape[:, :, None] * unit[:, None, :]).reshape(-1, 4)
    Ne = np.column_stack([-n, n])
    line = -(np.einsum("mi,mj->mij", A, Ne) + np.einsum("mi,mj->mij", Ne, A)) / length[:, None, None]
    line -= (r / length**2)[:, None, None] * np.einsum("mi,mj->mij", Ne, Ne)
    hessian = np.where((where == VERTEX)[:, None, None], vertex, line)
    k44 -= (w * p)[:, None, None] * hessian
    f4[~on], k44[~on] = 0.0, 0.0
    _scatter_numpy(f4, k44, edge_dofs[pair_edge], edge_slots[pair_edge], force, data)
    return energy


def friction_contact_numpy(
    x, discs, edges, edge_dofs, edge_slots, pair_edge, pair_disc, pair_eps, w,
    active, pressure, normal, dist, xi, regime, gap,
    lam_t, xi0, theta0, anchor, fmode, mu, eps_t_factor,
    force, data, tau, trial, slip, theta, grad,
):
    """Readable NumPy twin of :func:`solver.contact._disc_kernels.friction_contact` (same outputs)."""
    on = active & (anchor == regime)
    radius = discs[pair_disc, 2]
    eps = pair_eps
    e = x[edges[pair_edge, 1]] - x[edges[pair_edge, 0]]
    length = np.linalg.norm(e, axis=1)
    unit = e / length[:, None]
    n = normal
    tvec = np.column_stack([-n[:, 1], n[:, 0]])
    r = np.maximum(dist, 1e-14 * (radius + length))
    th = np.arctan2(n[:, 1], n[:, 0])
    dth = th - theta0
    dth -= 2.0 * np.pi * np.floor((dth + np.pi) / (2.0 * np.pi))
    shape = np.column_stack([1.0 - xi, xi])
    nq = (shape[:, :, None] * n[:, None, :]).reshape(-1, 4)
    vertex = regime == VERTEX
    sigma = np.where(np.einsum("mi,mi->m", tvec, unit) >= 0.0, 1.0, -1.0)
    shift = np.where(vertex, 0.0, xi - xi0)
    A = (shape[:, :, None] * unit[:, None, :]).reshape(-1, 4)
    Ne, Ee = np.column_stack([-n, n]), np.column_stack([-unit, unit])
    G_line = sigma[:, None] * (A + (gap / length)[:, None] * Ne - shift[:, None] * Ee)
    G_vertex = np.column_stack([(radius / r)[:, None] * tvec, np.zeros((len(xi), 2))])
    G = np.where(vertex[:, None], G_vertex, G_line)
    gt = radius * dth - np.where(vertex, 0.0, sigma * length * shift)
    tr = lam_t + eps_t_factor * eps * gt
    limit = mu * np.maximum(pressure, 0.0)
    slipping = np.where(fmode == FREE, np.abs(tr) > limit, fmode == FROZEN_OFF) & on
    s = np.where(tr >= 0.0, 1.0, -1.0)
    value = np.where(slipping, s * limit, tr)
    coef = np.where(pressure > 0.0, -s * mu * eps, 0.0)
    dtau = np.where(slipping[:, None], coef[:, None] * nq, (eps_t_factor * eps)[:, None] * G)
    h_vertex = np.zeros((len(xi), 4, 4))
    h_vertex[:, :2, :2] = (-radius / r**2)[:, None, None] * (
        np.einsum("mi,mj->mij", n, tvec) + np.einsum("mi,mj->mij", tvec, n)
    )
    outer = lambda p, q: np.einsum("mi,mj->mij", p, q) + np.einsum("mi,mj->mij", q, p)  # noqa: E731
    h_line = (sigma / length)[:, None, None] * (
        outer(nq, Ne) - (gap / length)[:, None, None] * outer(Ne, Ee)
        - shift[:, None, None] * np.einsum("mi,mj->mij", Ne, Ne)
    )
    hessian = np.where(vertex[:, None, None], h_vertex, h_line)
    k44 = w[:, None, None] * (np.einsum("mi,mj->mij", G, dtau) + value[:, None, None] * hessian)
    f4 = (w * value)[:, None] * G
    f4[~on], k44[~on] = 0.0, 0.0
    tau[:], trial[:], theta[:] = np.where(on, value, 0.0), np.where(on, tr, 0.0), np.where(on, th, 0.0)
    slip[:] = slipping
    grad[:] = np.where(on[:, None], G, 0.0)
    _scatter_numpy(f4, k44, edge_dofs[pair_edge], edge_slots[pair_edge], force, data)


def centres_inside_numpy(x, edges, discs, disc_ids, inside):
    """NumPy twin of :func:`solver.contact._disc_kernels.centres_inside` (same output)."""
    inside[:] = inside_material(x, edges, discs[disc_ids, :2]) if len(disc_ids) else []


def _scatter_numpy(f4, k44, dofs, slots, force, data):
    """NumPy twin of the kernels' scatter: (m, 4) forces and (m, 4, 4) tangents."""
    np.add.at(force, dofs.ravel(), f4.ravel())
    flat = k44.reshape(len(f4), 16)
    valid = slots >= 0
    np.add.at(data, slots[valid], flat[valid])


def count_and_freeze(state, freeze_after):
    """Count a Newton iteration of a contact ``state``; after ``freeze_after`` of them,
    freeze its active set (and stick/slip flags) at the last evaluation (anti-chattering)."""
    state.iterations += 1
    if state.frozen or state.iterations <= freeze_after or state.last is None:
        return
    ev = state.last
    state.mode[:] = np.where(ev.active, FROZEN_ON, FROZEN_OFF)
    if ev.friction:
        state.fmode[:] = np.where(ev.slip, FROZEN_OFF, FROZEN_ON)
    state.frozen = True
