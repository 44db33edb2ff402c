"""Contact of the continuum's boundary with rigid discs: set-up, broad phase, term.

The formulation (``docs/contact.md``):

* **Surfaces.** The slave surface is the boundary of the analysed continuum: the cell
  sides that belong to exactly one kept cell, oriented with the material on the left.
  The masters are rigid discs (the scene's obstacles and every mask with s = 1), with
  the closed-form gap g = |x - c| - R and normal n = (x - c)/|x - c|.
* **Contact points.** Every (edge, disc) pair that the broad phase keeps gets its own
  composite midpoint rule on the edge. The spacing h = min(sqrt(8 R delta), R) is set
  by the disc radius R and the penetration tolerance delta, so that between two points
  that meet the tolerance the straight edge cannot penetrate the disc by more than
  about 2 delta, and a disc smaller than an edge cannot slip between points.
* **Augmented Lagrangian.** Per point a multiplier lam >= 0 (pressure, MPa) and the
  penalty eps; the point is active when lam - eps g > 0 and then carries the pressure
  p = lam - eps g. Energy sum w (<lam - eps g>+^2 - lam^2) / (2 eps). The nested Uzawa
  update lam <- p runs in :mod:`solver.contact_stepping` after each converged Newton
  solve.
* **Coulomb friction** (mu > 0 only): stick/slip return mapping on the arc-length slip
  against the disc, with tangential multipliers and anchors (see
  :func:`solver._contact_kernels.friction_contact`).

The numba kernels live in :mod:`solver._contact_kernels`; their NumPy twins are
:func:`normal_contact_numpy` and :func:`friction_contact_numpy`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from . import _contact_kernels as kernels
from ._contact_kernels import FREE, FROZEN_OFF, FROZEN_ON
from .result import ContactLevel

#: Broad phase: largest stretch assumed along any material path (-). A boundary point
#: at path distance rho from a fully fixed node then moves at most (1 + STRETCH) rho.
STRETCH_BOUND = 2.0
#: Contact points per (edge, disc) pair, fewest and most.
MIN_POINTS, MAX_POINTS = 4, 1024
#: Set to False to disable the effect pruning (benchmarks of what pruning saves):
#: 'auto' then builds the term for every disc with no broad phase.
PRUNE = True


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
    keys = np.sort(sides, axis=1)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    return sides[counts[inverse.ravel()] == 1]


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
    ne, k = len(edges), len(discs)
    gaps = segment_gaps(
        np.tile(nodes[edges[:, 0]], (k, 1)), np.tile(nodes[edges[:, 1]], (k, 1)),
        np.repeat(discs[:, :2], ne, axis=0), np.repeat(discs[:, 2], ne),
    ).reshape(k, ne).min(axis=1)
    inside = inside_material(nodes, edges, discs[:, :2])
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


def points_per_edge(length, radius, delta):
    """Number of midpoint-rule points on an edge of ``length`` for a disc of ``radius``.

    The spacing h = min(sqrt(8 R delta), R) keeps the sagitta of the disc between two
    points, h^2 / (8 R), below delta, and h below R.
    """
    spacing = np.minimum(np.sqrt(8.0 * radius * delta), radius)
    return np.clip(np.ceil(length / spacing), MIN_POINTS, MAX_POINTS).astype(np.int64)


@dataclass
class DiscMotion:
    """Prescribed rigid translation of the discs with the load factor (tests, benchmarks).

    Attributes
    ----------
    knots : ndarray, shape (m,)
        Increasing load factors.
    offsets : ndarray, shape (m, k, 2)
        Disc-centre offsets (mm) at the knots; linear in between, constant outside.
    """

    knots: np.ndarray
    offsets: np.ndarray

    def at(self, load_factor):
        """Offsets (k, 2) at ``load_factor``."""
        m, k, _ = self.offsets.shape
        flat = self.offsets.reshape(m, 2 * k)
        return np.array([np.interp(load_factor, self.knots, flat[:, j]) for j in range(2 * k)]).reshape(k, 2)

    @property
    def extent(self):
        """Largest offset of each disc (mm), shape (k,)."""
        return np.linalg.norm(self.offsets, axis=2).max(axis=0)


@dataclass
class ContactState:
    """Per-point history and solver flags of one analysis (copied on snapshot).

    Attributes
    ----------
    lam_n, lam_t : ndarray, shape (n,)
        Normal (>= 0) and tangential multipliers (MPa).
    theta0 : ndarray, shape (n,)
        Stick anchors: angle on the disc (rad).
    anchored : ndarray of bool, shape (n,)
    mode, fmode : ndarray of int8, shape (n,)
        Frozen normal / friction flags (FREE when not frozen).
    frozen : bool
    iterations : int
        Newton iterations of the current solve.
    load_factor : float
        Where the discs are (moving discs only).
    last : Evaluation or None
        The last evaluation (used for freezing and for the level record).
    """

    lam_n: np.ndarray
    lam_t: np.ndarray
    theta0: np.ndarray
    anchored: np.ndarray
    mode: np.ndarray
    fmode: np.ndarray
    frozen: bool = False
    iterations: int = 0
    load_factor: float = 0.0
    last: object = None

    def copy(self):
        return ContactState(
            self.lam_n.copy(), self.lam_t.copy(), self.theta0.copy(), self.anchored.copy(),
            self.mode.copy(), self.fmode.copy(), self.frozen, self.iterations, self.load_factor, None,
        )


@dataclass
class Evaluation:
    """Per-point results of one contact evaluation (arrays of shape (n,) unless noted)."""

    energy: float
    force: np.ndarray  # (ndof,)
    gap: np.ndarray
    pressure: np.ndarray
    normal: np.ndarray  # (n, 2)
    dist: np.ndarray
    active: np.ndarray
    seg_gap: np.ndarray  # (m,)
    tau: np.ndarray
    trial: np.ndarray
    slip: np.ndarray
    theta: np.ndarray
    friction: bool  # the friction kernel ran


@dataclass
class Augmentation:
    """Outcome of one multiplier update."""

    converged: bool
    penetration: float  #: largest penetration (mm)
    stick_slip: float  #: largest elastic slip of a sticking point (mm)
    change: float  #: |change of the multiplier nodal forces| / |their value| (-)


@dataclass(eq=False)
class ContactTerm:
    """Contact of one continuum with its discs; the object Newton talks to.

    Built by :func:`contact_term`; :meth:`bind` attaches the dof layout. Newton calls
    :meth:`add_to` per evaluation and :meth:`iteration` per iteration, and reads
    :attr:`symmetric`; :mod:`solver.contact_stepping` drives everything else.
    """

    reference: np.ndarray  #: (p, 2) reference node positions (mm)
    edges: np.ndarray  #: (ne, 2) boundary edges
    discs: np.ndarray  #: (k, 3) every disc of the analysis, in the caller's order
    simulated: np.ndarray  #: (k,) bool, disc large enough to be simulated
    penalty: float  #: eps (N/mm^3)
    thickness: float  #: out-of-plane thickness (mm)
    bound: np.ndarray  #: (p,) displacement bound of the broad phase (mm)
    delta: float  #: penetration tolerance (mm)
    eps_t_factor: float
    mu: float
    settings: object  #: the scene's ContactSettings
    motion: DiscMotion = None
    pair_edge: np.ndarray = None  #: (m,) edge of each (edge, disc) pair, disc-major order
    pair_disc: np.ndarray = None  #: (m,)
    pair_start: np.ndarray = None  #: (m + 1,) first point of each pair
    pair_eps: np.ndarray = None  #: (m,) penalty of each pair (N/mm^3)
    xi: np.ndarray = None  #: (n,) edge parameter of each point
    w: np.ndarray = None  #: (n,) weight: edge length share times thickness (mm^2)
    point_pair: np.ndarray = None  #: (n,)
    setup_time: float = 0.0
    edge_dofs: np.ndarray = None
    edge_slots: np.ndarray = None
    timings: dict = field(default_factory=dict)
    _symmetric: bool = True
    _friction_ran: bool = False

    # -- set-up ---------------------------------------------------------------------
    def set_pairs(self, pair_edge, pair_disc):
        """Lay out the contact points of the given (edge, disc) pairs (disc-major order)."""
        nodes = self.reference
        lengths = np.linalg.norm(nodes[self.edges[pair_edge, 1]] - nodes[self.edges[pair_edge, 0]], axis=1)
        counts = points_per_edge(lengths, self.discs[pair_disc, 2], self.delta)
        self.pair_edge = np.asarray(pair_edge, dtype=np.int64)
        self.pair_disc = np.asarray(pair_disc, dtype=np.int64)
        self.pair_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.pair_eps = np.full(len(counts), self.penalty)
        self.point_pair = np.repeat(np.arange(len(counts)), counts)
        local = np.arange(self.pair_start[-1]) - self.pair_start[self.point_pair]
        self.xi = (local + 0.5) / counts[self.point_pair]
        self.w = lengths[self.point_pair] / counts[self.point_pair] * self.thickness

    def widen(self, state):
        """Take every (edge, disc) pair from now on (the broad-phase bound was exceeded).

        Returns
        -------
        ContactState
            ``state`` carried over to the new points (new points start open).
        """
        ne = len(self.edges)
        old_keys = self.pair_disc * ne + self.pair_edge
        old_start, old_counts = self.pair_start[:-1], np.diff(self.pair_start)
        self.bound = np.full(len(self.reference), np.inf)
        pair_edge, pair_disc = _reachable_pairs(
            self.reference, self.edges, self.discs, self.simulated, self.bound, 0.0, np.zeros(len(self.discs))
        )
        self.set_pairs(pair_edge, pair_disc)
        new = self.initial_state()
        where = np.searchsorted(self.pair_disc * ne + self.pair_edge, old_keys)
        source = np.repeat(old_start, old_counts) + _ranges(old_counts)
        target = np.repeat(self.pair_start[where], old_counts) + _ranges(old_counts)
        for name in ("lam_n", "lam_t", "theta0", "anchored"):
            getattr(new, name)[target] = getattr(state, name)[source]
        return new

    @property
    def npoints(self):
        return len(self.xi)

    @property
    def point_disc(self):
        return self.pair_disc[self.point_pair]

    @property
    def point_edge(self):
        return self.pair_edge[self.point_pair]

    def bind(self, layout, timings=None):
        """Attach the dof layout (slot map of the edge blocks) and a timings dict."""
        a, b = self.edges[:, 0], self.edges[:, 1]
        self.edge_dofs = np.column_stack([2 * a, 2 * a + 1, 2 * b, 2 * b + 1]).astype(np.int64)
        self.edge_slots = edge_slot_map(layout, self.edge_dofs)
        if timings is not None:
            self.timings = timings
        return self

    def initial_state(self):
        n = self.npoints
        zeros = np.zeros(n)
        return ContactState(
            zeros.copy(), zeros.copy(), zeros.copy(), np.zeros(n, dtype=bool),
            np.zeros(n, dtype=np.int8), np.zeros(n, dtype=np.int8),
        )

    def discs_at(self, load_factor):
        """Disc array (k, 3) at ``load_factor`` (moved if a motion is prescribed)."""
        if self.motion is None:
            return self.discs
        moved = self.discs.copy()
        moved[:, :2] += self.motion.at(load_factor)
        return moved

    # -- the Newton interface --------------------------------------------------------
    @property
    def symmetric(self):
        """False while friction forces are present (the tangent is then unsymmetric)."""
        return self._symmetric

    def prepare(self, state, load_factor):
        """Start a Newton solve at ``load_factor``: unfreeze, decide symmetry."""
        state.load_factor = float(load_factor)
        state.iterations = 0
        state.frozen = False
        state.mode[:] = FREE
        state.fmode[:] = FREE
        # Friction acts only at anchored points; without them the tangent is symmetric.
        self._symmetric = not (self.mu > 0.0 and bool(state.anchored.any()))

    def add_to(self, data, u, state):
        """Add the contact tangent to ``data`` in place.

        Returns
        -------
        energy : float
            Contact energy (N mm).
        force : ndarray, shape (ndof,)
            Contact force, gradient of the energy plus friction (N).
        """
        ev = self.evaluate(u, state, data)
        state.last = ev
        return ev.energy, ev.force

    def iteration(self, state):
        """Count a Newton iteration; freeze the active set after ``freeze_after``."""
        state.iterations += 1
        if state.frozen or state.iterations <= self.settings.freeze_after or state.last is None:
            return
        ev = state.last
        state.mode[:] = np.where(ev.active, FROZEN_ON, FROZEN_OFF)
        if ev.friction:
            state.fmode[:] = np.where(ev.slip, FROZEN_OFF, FROZEN_ON)
        state.frozen = True

    def effects_ran(self):
        return {"contact": True, "friction": self._friction_ran}

    # -- evaluation --------------------------------------------------------------------
    def evaluate(self, u, state, data=None, free=False, use_numba=True):
        """Contact forces, tangent (into ``data``) and per-point results at ``u``.

        ``free`` ignores frozen flags (the re-check of a frozen solve).
        """
        x = self.reference + u.reshape(-1, 2)
        discs = self.discs_at(state.load_factor)
        n, m = self.npoints, len(self.pair_edge)
        mode = np.zeros(n, dtype=np.int8) if free else state.mode
        fmode = np.zeros(n, dtype=np.int8) if free else state.fmode
        if data is None:
            data = np.zeros(int(self.edge_slots.max(initial=-1)) + 1)
        force = np.zeros(u.size)
        normal_kernel = kernels.normal_contact if use_numba else normal_contact_numpy
        gap, pressure, dist = np.empty(n), np.empty(n), np.empty(n)
        normal, active, seg_gap = np.empty((n, 2)), np.empty(n, dtype=bool), np.empty(m)
        energy = normal_kernel(
            x, discs, self.edges, self.edge_dofs, self.edge_slots, self.pair_edge, self.pair_disc,
            self.pair_start, self.pair_eps, self.xi, self.w, state.lam_n, mode,
            force, data, gap, pressure, normal, dist, active, seg_gap,
        )
        tau, trial, theta = np.zeros(n), np.zeros(n), np.zeros(n)
        slip = np.zeros(n, dtype=bool)
        run_friction = self.mu > 0.0 and bool(np.any(active & state.anchored))
        if run_friction:
            t0 = time.perf_counter()
            friction_kernel = kernels.friction_contact if use_numba else friction_contact_numpy
            friction_kernel(
                discs, self.edges, self.edge_dofs, self.edge_slots, self.pair_edge, self.pair_disc,
                self.pair_start, self.pair_eps, self.xi, self.w, active, pressure, normal, dist,
                state.lam_t, state.theta0, state.anchored, fmode, self.mu, self.eps_t_factor,
                force, data, tau, trial, slip, theta,
            )
            self._friction_ran = True
            self.timings["friction"] = self.timings.get("friction", 0.0) + time.perf_counter() - t0
        return Evaluation(
            float(energy), force, gap, pressure, normal, dist, active, seg_gap, tau, trial, slip,
            theta, run_friction,
        )

    def point_forces(self, ev):
        """Force each point exerts on its disc, shape (n, 2) (N)."""
        f = -(self.w * ev.pressure)[:, None] * ev.normal
        if ev.friction:
            radius = self.discs[self.point_disc, 2]
            scale = np.where(ev.dist > 0.0, radius / np.maximum(ev.dist, 1e-300), 0.0)
            tangent = np.column_stack([-ev.normal[:, 1], ev.normal[:, 0]])
            f += (self.w * ev.tau * scale)[:, None] * tangent
        return f

    def _nodal(self, vectors, ndof):
        """Spread point vectors (n, 2) to the edge nodes, shape (ndof,)."""
        dofs = self.edge_dofs[self.point_edge]  # (n, 4)
        shape = np.column_stack([1.0 - self.xi, 1.0 - self.xi, self.xi, self.xi])
        values = shape * np.tile(vectors, (1, 2))
        return np.bincount(dofs.ravel(), weights=values.ravel(), minlength=ndof)

    # -- augmentation and checks --------------------------------------------------------
    def recheck(self, u, state):
        """Points whose frozen flag is wrong at ``u`` by more than the tolerance band.

        Returns
        -------
        int
            Number of flips (0 when the frozen solution is a true solution).
        """
        if not state.frozen:
            return 0
        ev = self.evaluate(u, state, free=True)
        eps = self.pair_eps[self.point_pair]
        band = eps * self.delta
        trial = state.lam_n - eps * ev.gap
        flips = np.count_nonzero((state.mode == FROZEN_ON) & (trial < -band))
        flips += np.count_nonzero((state.mode == FROZEN_OFF) & (trial > band))
        if ev.friction:
            both = ev.active & state.anchored & (state.mode == FROZEN_ON)
            limit = self.mu * np.maximum(ev.pressure, 0.0)
            band_t = self.eps_t_factor * band
            flips += np.count_nonzero(both & (state.fmode == FROZEN_ON) & (np.abs(ev.trial) > limit + band_t))
            flips += np.count_nonzero(both & (state.fmode == FROZEN_OFF) & (np.abs(ev.trial) < limit - band_t))
        return int(flips)

    def augment(self, u, state, force_tol):
        """Uzawa update of the multipliers at the converged ``u``; convergence check.

        The evaluation uses the flags Newton converged with, so the recorded contact
        forces are the ones in equilibrium with the elastic and applied forces.

        Parameters
        ----------
        u : ndarray, shape (ndof,)
        state : ContactState
            Updated in place (multipliers, anchors); ``state.last`` holds the evaluation.
        force_tol : float
            Absolute floor of the multiplier-force change (N).
        """
        ev = self.evaluate(u, state)
        state.last = ev
        ndof = u.size
        eps = self.pair_eps[self.point_pair]
        lam_n = np.where(ev.active, np.maximum(ev.pressure, 0.0), 0.0)
        tangent = np.column_stack([-ev.normal[:, 1], ev.normal[:, 0]])
        delta_vec = (self.w * (lam_n - state.lam_n))[:, None] * ev.normal
        value_vec = (self.w * lam_n)[:, None] * ev.normal
        stick_slip = 0.0
        if self.mu > 0.0:
            lam_t, theta0, anchored, stick_slip = self._friction_update(ev, state, eps)
            radius = self.discs[self.point_disc, 2]
            scale = np.where(ev.dist > 0.0, radius / np.maximum(ev.dist, 1e-300), 0.0)
            delta_vec += (self.w * scale * (lam_t - state.lam_t))[:, None] * tangent
            value_vec += (self.w * scale * lam_t)[:, None] * tangent
            state.lam_t, state.theta0, state.anchored = lam_t, theta0, anchored
        penetration = float(max(0.0, -ev.gap.min(initial=np.inf))) if self.npoints else 0.0
        change = np.linalg.norm(self._nodal(delta_vec, ndof))
        scale = np.linalg.norm(self._nodal(value_vec, ndof))
        state.lam_n = lam_n
        converged = (
            penetration <= self.delta
            and stick_slip <= self.delta
            and change <= self.settings.multiplier_tol * scale + force_tol
        )
        return Augmentation(bool(converged), penetration, stick_slip, float(change / max(scale, 1e-300)))

    def _friction_update(self, ev, state, eps):
        """Return mapping update: stick keeps the anchor, slip moves it to the point."""
        active = ev.active & (ev.pressure > 0.0)
        old = active & state.anchored
        lam_t = np.where(old, ev.tau, 0.0)
        theta0 = np.where(old & ev.slip, ev.theta, state.theta0)
        new = active & ~state.anchored
        # A newly touching point is anchored where it is, with no tangential traction.
        theta0 = np.where(new, np.arctan2(ev.normal[:, 1], ev.normal[:, 0]), theta0)
        stick = old & ~ev.slip
        eps_t = self.eps_t_factor * eps
        elastic = np.abs(ev.trial - state.lam_t) / eps_t
        stick_slip = float(elastic[stick].max(initial=0.0))
        return lam_t, theta0, active, stick_slip

    # -- history and broad-phase checks ---------------------------------------------------
    def level_record(self, state):
        """:class:`~solver.result.ContactLevel` of the last augmentation's evaluation."""
        k = len(self.discs)
        ev = state.last
        if ev is None or self.npoints == 0:
            return empty_level(k)
        disc = self.point_disc
        on = ev.active
        active = np.bincount(disc[on], minlength=k) > 0
        f = self.point_forces(ev)
        force = np.column_stack([np.bincount(disc, weights=f[:, i], minlength=k) for i in range(2)])
        stick = np.where(active, 2, 0).astype(np.int8)
        if self.mu > 0.0:
            slipping = np.bincount(disc[on & ev.slip], minlength=k) > 0
            stick[active & ~slipping] = 1
        penetration = float(max(0.0, -ev.gap.min(initial=np.inf)))
        return ContactLevel(active, force, penetration, stick)

    def disc_gaps(self, u, load_factor):
        """Smallest exact gap of each disc to the boundary edges of its pairs (mm), (k,)."""
        x = self.reference + u.reshape(-1, 2)
        discs = self.discs_at(load_factor)
        gaps = np.full(len(self.discs), np.inf)
        if len(self.pair_edge):
            e = self.edges[self.pair_edge]
            d = self.pair_disc
            g = segment_gaps(x[e[:, 0]], x[e[:, 1]], discs[d, :2], discs[d, 2])
            np.minimum.at(gaps, d, g)
        return gaps

    def outside_bound(self, u):
        """True if a boundary node moved farther than the broad phase assumed."""
        nodes = np.unique(self.edges)
        moved = np.linalg.norm(u.reshape(-1, 2)[nodes], axis=1)
        return bool(np.any(moved > self.bound[nodes]))


def _ranges(counts):
    """0..c-1 for every c in ``counts``, concatenated."""
    return np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)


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
    r = np.repeat(local, 4, axis=1)
    c = np.tile(local, (1, 4))
    valid = (r >= 0) & (c >= 0)
    wanted = np.where(valid, r * nfree + c, 0)
    slots = np.searchsorted(keys, wanted)
    if np.any(valid & ((slots >= len(keys)) | (keys[np.minimum(slots, len(keys) - 1)] != wanted))):
        raise ValueError("a boundary-edge block is missing from the tangent pattern")
    return np.where(valid, slots, -1).astype(np.int64)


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
        Unused by the geometric broad phase; kept for the analysis interface.
    motion : DiscMotion, optional
        Prescribed disc translation with the load factor.

    Returns
    -------
    term : ContactTerm or None
        None when contact is 'auto' and no disc can be reached, or the design is
        infeasible.
    reason : str
        "disc penetrates material at rest: ..." when a disc overlaps the material
        before load (the design is then infeasible), else "".
    """
    del f_ext  # the bound is geometric (see docs/contact.md, "Broad phase")
    t0 = time.perf_counter()
    settings = scene.contact
    discs = np.asarray(discs, dtype=float).reshape(-1, 3)
    delta = settings.penetration_tol * scene.cell_radius
    edges = boundary_edges(continuum.cells)
    # A disc no larger than the penetration tolerance cannot be resolved: ignored.
    simulated = discs[:, 2] > delta
    reason = rest_penetration(continuum.nodes, edges, discs[simulated], delta, np.flatnonzero(simulated))
    if reason:
        return None, reason
    prune = PRUNE or scene.effects.contact == "on"
    bound = displacement_bound(continuum.nodes, continuum.cells, continuum.fixed)
    if not prune:
        bound = np.full(len(continuum.nodes), np.inf)
    extent = motion.extent if motion is not None else np.zeros(len(discs))
    pair_edge, pair_disc = _reachable_pairs(
        continuum.nodes, edges, discs, simulated, bound, settings.reach_margin * scene.cell_radius, extent
    )
    if len(pair_edge) == 0 and scene.effects.contact == "auto" and PRUNE:
        return None, ""
    term = ContactTerm(
        reference=continuum.nodes, edges=edges, discs=discs, simulated=simulated,
        penalty=settings.penalty * scene.E / scene.cell_radius, thickness=scene.thickness,
        bound=bound, delta=delta, eps_t_factor=settings.tangential_penalty,
        mu=float(scene.effects.friction), settings=settings, motion=motion,
    )
    term.set_pairs(pair_edge, pair_disc)
    term.setup_time = time.perf_counter() - t0
    return term, ""


def _reachable_pairs(nodes, edges, discs, simulated, bound, margin, extent):
    """(edge, disc) pairs whose reference gap is within the edge's displacement bound."""
    ne = len(edges)
    disc_ids = np.flatnonzero(simulated)
    if ne == 0 or len(disc_ids) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    e_idx = np.tile(np.arange(ne), len(disc_ids))
    d_idx = np.repeat(disc_ids, ne)
    gaps = segment_gaps(nodes[edges[e_idx, 0]], nodes[edges[e_idx, 1]], discs[d_idx, :2], discs[d_idx, 2])
    reach = np.maximum(bound[edges[e_idx, 0]], bound[edges[e_idx, 1]]) + margin + extent[d_idx]
    keep = gaps <= reach
    order = np.lexsort((e_idx[keep], d_idx[keep]))  # disc-major: each disc's pairs together
    return e_idx[keep][order], d_idx[keep][order]


# -- NumPy twins of the kernels ---------------------------------------------------------


def normal_contact_numpy(
    x, discs, edges, edge_dofs, edge_slots, pair_edge, pair_disc, pair_start, pair_eps,
    xi, w, lam, mode, force, data, gap, pressure, normal, dist, active, seg_gap,
):
    """Readable NumPy twin of :func:`solver._contact_kernels.normal_contact` (same outputs)."""
    counts = np.diff(pair_start)
    pair = np.repeat(np.arange(len(pair_edge)), counts)
    e = pair_edge[pair]
    d = pair_disc[pair]
    eps = pair_eps[pair]
    a, b = x[edges[:, 0]], x[edges[:, 1]]
    seg_gap[:] = segment_gaps(a[pair_edge], b[pair_edge], discs[pair_disc, :2], discs[pair_disc, 2])
    lam_max = np.zeros(len(pair_edge))
    np.maximum.at(lam_max, pair, lam)
    forced = np.zeros(len(pair_edge), dtype=bool)
    np.logical_or.at(forced, pair, mode == FROZEN_ON)
    skipped = (~forced & (pair_eps * seg_gap >= lam_max))[pair]
    edge_vec = b[e] - a[e]
    length = np.linalg.norm(edge_vec, axis=1)
    length = np.where(length > 0.0, length, 1.0)
    fallback = -np.column_stack([edge_vec[:, 1], -edge_vec[:, 0]]) / length[:, None]
    r_vec = a[e] + xi[:, None] * edge_vec - discs[d, :2]
    r = np.linalg.norm(r_vec, axis=1)
    radius = discs[d, 2]
    ok = r > 1e-14 * (radius + length)
    n = np.where(ok[:, None], r_vec / np.where(ok, r, 1.0)[:, None], fallback)
    g = r - radius
    trial = lam - eps * g
    on = np.where(mode == FREE, trial > 0.0, mode == FROZEN_ON) & ~skipped
    gap[:] = np.where(skipped, seg_gap[pair], g)
    dist[:] = np.where(skipped, 0.0, r)
    normal[:] = np.where(skipped[:, None], 0.0, n)
    active[:] = on
    p = np.where(on, trial, 0.0)
    pressure[:] = p
    energy = np.sum(w * (p * p - lam * lam) / (2.0 * eps))
    f_point = -(w * p)[:, None] * n
    soft = p / np.maximum(r, 1e-14 * (radius + length))
    nn = np.einsum("ki,kj->kij", n, n)
    k_point = w[:, None, None] * (eps[:, None, None] * nn - soft[:, None, None] * (np.eye(2) - nn))
    k_point[~on] = 0.0
    _scatter_numpy(f_point, k_point, xi, edge_dofs[e], edge_slots[e], force, data)
    return energy


def friction_contact_numpy(
    discs, edges, edge_dofs, edge_slots, pair_edge, pair_disc, pair_start, pair_eps,
    xi, w, active, pressure, normal, dist, lam_t, theta0, anchored, fmode, mu, eps_t_factor,
    force, data, tau, trial, slip, theta,
):
    """Readable NumPy twin of :func:`solver._contact_kernels.friction_contact` (same outputs)."""
    pair = np.repeat(np.arange(len(pair_edge)), np.diff(pair_start))
    e = pair_edge[pair]
    radius = discs[pair_disc[pair], 2]
    eps = pair_eps[pair]
    eps_t = eps_t_factor * eps
    on = active & anchored
    n = normal
    t = np.column_stack([-n[:, 1], n[:, 0]])
    r = np.maximum(dist, 1e-14 * (radius + 1.0))
    th = np.arctan2(n[:, 1], n[:, 0])
    dth = th - theta0
    dth -= 2.0 * np.pi * np.floor((dth + np.pi) / (2.0 * np.pi))
    tr = lam_t + eps_t * radius * dth
    limit = mu * np.maximum(pressure, 0.0)
    slipping = np.where(fmode == FREE, np.abs(tr) > limit, fmode == FROZEN_OFF) & on
    s = np.where(tr >= 0.0, 1.0, -1.0)
    value = np.where(slipping, s * limit, tr)
    G = (radius / r)[:, None] * t  # d g_T / dx
    coef = np.where(pressure > 0.0, -s * mu * eps, 0.0)
    dtau = np.where(slipping[:, None], coef[:, None] * n, eps_t[:, None] * G)
    H = (-radius / (r * r))[:, None, None] * (np.einsum("ki,kj->kij", n, t) + np.einsum("ki,kj->kij", t, n))
    k_point = w[:, None, None] * (np.einsum("ki,kj->kij", G, dtau) + value[:, None, None] * H)
    f_point = (w * value)[:, None] * G
    f_point[~on] = 0.0
    k_point[~on] = 0.0
    tau[:] = np.where(on, value, 0.0)
    trial[:] = np.where(on, tr, 0.0)
    theta[:] = np.where(on, th, 0.0)
    slip[:] = slipping
    _scatter_numpy(f_point, k_point, xi, edge_dofs[e], edge_slots[e], force, data)


def _scatter_numpy(f_point, k_point, xi, dofs, slots, force, data):
    """NumPy twin of the kernels' per-point scatter: (n, 2) forces, (n, 2, 2) tangents."""
    shape = np.column_stack([1.0 - xi, xi])  # (n, 2)
    f_nodes = shape[:, :, None] * f_point[:, None, :]  # (n, 2 nodes, 2)
    np.add.at(force, dofs.ravel(), f_nodes.reshape(-1))
    block = np.einsum("ka,kb,kij->kaibj", shape, shape, k_point).reshape(len(xi), 16)
    valid = slots >= 0
    np.add.at(data, slots[valid], block[valid])
