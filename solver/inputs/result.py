"""Outcome of one analysis: status taxonomy and the result record."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np


class Status(str, Enum):
    """Why an analysis ended. Only ``CONVERGED`` carries a complete path."""

    CONVERGED = "converged"
    NOT_CONVERGED = "not_converged"  #: load stepping gave up; ``load_reached`` says how far
    INVERTED_ELEMENT = "inverted_element"  #: every trial state had J <= 0 somewhere
    SINGULAR_SYSTEM = "singular_system"  #: the tangent could not be factorised
    NON_FINITE = "non_finite"  #: a residual, tangent or solution held NaN/inf
    TIMEOUT = "timeout"  #: the cooperative wall-clock deadline passed
    INFEASIBLE = "infeasible"  #: rejected before any FE work (empty, ports cut off, ...)
    CONTACT_NOT_CONVERGED = "contact_not_converged"  #: augmentation cap reached
    CONTACT_CHATTERING = "contact_chattering"  #: active set kept flipping after cut-backs
    INTERNAL_ERROR = "internal_error"  #: a bug: the reason holds the exception; please report it

    @property
    def ok(self):
        return self is Status.CONVERGED


@dataclass
class ContactLevel:
    """Contact state at one converged load level.

    Attributes
    ----------
    active : ndarray of bool, shape (k,)
        Disc is touched by the continuum.
    force : ndarray, shape (k, 2)
        Total force the continuum exerts on each disc (N).
    max_penetration : float
        Largest penetration over all contact points (mm, >= 0).
    stick : ndarray of int8, shape (k,)
        Per disc: 0 inactive, 1 all active points stick, 2 some slip.
    """

    active: np.ndarray
    force: np.ndarray
    max_penetration: float
    stick: np.ndarray


@dataclass
class Result:
    """Record of one call of :func:`solver.analyze`.

    Attributes
    ----------
    status : Status
    reason : str
        One human sentence; empty only when converged.
    path : ndarray, shape (n+1, 2)
        Output-port position (mm) at every converged load level, undeformed first.
        Holds only converged levels; a failed analysis keeps the levels it reached.
    load_factors : ndarray, shape (n+1,)
        Load fraction (0..1) of each path point.
    volume_fraction : float
        Smoothed solid area over the full design-region area (-); NaN only if infeasible
        before a mesh existed.
    nodes : ndarray, shape (p, 2)
        Reference (smoothed) node positions of the analysed continuum (mm).
    cells : ndarray of int, shape (c, 6)
        Node indices of each cell, counter-clockwise.
    displacements : ndarray, shape (n+1, p, 2)
        Nodal displacement (mm) at every converged level.
    discs : ndarray, shape (k, 3)
        All rigid discs of the scene and design: x, y, radius (mm).
    contact : list of ContactLevel
        One per converged level (empty list when contact did not run).
    effects : dict
        Which physics actually ran: ``geometric_nonlinearity``, ``contact``, ``friction``,
        ``self_contact``.
    timings : dict
        Seconds per phase: ``mesh`` (masks + smoothing), ``shape_functions``, ``assembly``,
        ``linear_solve``, ``contact``, ``total``.
    newton_iterations : int
        Total Newton iterations over all increments and retries.
    factorizations : int
        Tangent factorisations (iterations reuse a factor while it converges fast).
    load_reached : float
        Largest converged load fraction.
    dropped_discs : ndarray of int
        Indices into ``discs`` of design discs left out of the contact problem because
        they met the material at rest (``contact.rest_overlap: drop``); never active.
    work : dict
        Further counted work: ``failed_increments`` (failed increment solves, each cut
        back; see ``limits.max_failed_increments``), ``augmentations`` (contact
        multiplier updates) and ``reversed_directions`` (Newton directions reversed
        because the potential rose along them: an indefinite tangent).
    self_contact : list of SelfContactLevel
        One per converged level when self-contact ran (see :mod:`solver.contact.self_contact`),
        else empty.
    crossings : ndarray of int, shape (n+1,)
        Pairs of deformed boundary edges that cross (deeper than the crossing
        tolerance) at every converged level, checked whatever the effect switch.
    """

    status: Status
    reason: str = ""
    path: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    load_factors: np.ndarray = field(default_factory=lambda: np.zeros(0))
    volume_fraction: float = float("nan")
    nodes: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    cells: np.ndarray = field(default_factory=lambda: np.zeros((0, 6), dtype=np.int64))
    displacements: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2)))
    discs: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact: list = field(default_factory=list)
    effects: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    newton_iterations: int = 0
    factorizations: int = 0
    load_reached: float = 0.0
    dropped_discs: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    work: dict = field(default_factory=dict)
    self_contact: list = field(default_factory=list)
    crossings: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def ok(self):
        return self.status is Status.CONVERGED

    @property
    def crosses_itself(self):
        """The deformed boundary crosses itself at some converged level."""
        return bool(np.any(np.asarray(self.crossings) > 0))

    @property
    def first_crossing(self):
        """Load fraction of the first converged level that crosses itself (None if none)."""
        levels = np.flatnonzero(np.asarray(self.crossings) > 0)
        return float(self.load_factors[levels[0]]) if len(levels) else None

    @property
    def touches_itself(self):
        """Load fraction at which self-contact first acts (None if never)."""
        for factor, level in zip(self.load_factors, self.self_contact):
            if level.pairs:
                return float(factor)
        return None

    @property
    def contact_onset(self):
        """Load fraction of the first converged level where a disc or a member is touched
        (NaN if never)."""
        for k, factor in enumerate(self.load_factors):
            disc = k < len(self.contact) and bool(np.any(self.contact[k].active))
            own = k < len(self.self_contact) and bool(np.any(self.self_contact[k].touching))
            if disc or own:
                return float(factor)
        return math.nan
