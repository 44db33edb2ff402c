"""How far a traced output path is from its target, in the designer's units.

The objective (:mod:`campaign.search.objective`) compares shapes by Fourier
descriptors, which by construction ignore where a path lies and (except for one
weak term) which way it points. A designer asks something else: *if I make this
part, how many millimetres is the port off the path I drew?* This module answers
that, and nothing here is a score the search needs to be smooth:

* the target (a displacement path starting at the origin) is **anchored at the
  undeformed output port**, i.e. at the traced path's first point;
* both paths are resampled to ``samples`` points equally spaced in arc length;
* ``hausdorff``: the largest distance from a point of either path to the other
  path (exact point-to-polyline distances from the resampled points);
* ``mean``: the mean of the two directed mean distances (each the arc-length
  average of the distance from one path to the other, trapezoidal rule);
* ``pointwise_mean``: the mean distance between *corresponding* points, the
  points at the same fraction of each path's own length (this is what the
  objective's position term uses; it also penalises a path that covers the
  right curve at the wrong pace, e.g. too short);
* ``length_ratio`` = traced length / target length;
* ``direction_error``: the angle between the initial directions, each the chord
  over the first ``direction_fraction`` of its path's length (deg, wrapped to
  (-180, 180]);
* per target kink: the target's turn, the traced path's turn at the same fraction
  of its own length (chord directions over windows of up to ``kink_window`` of
  its length before and after), and whether a contact onset lies within ``onset_tolerance`` (fraction
  of the traced length) of that point.

Distances are in mm and also given as fractions of the target length. The
module is pure (numpy only) and is used by the report, ``evaluate
--compare-store``, the objective's position term and the benchmarks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Points both paths are resampled to for the distances.
SAMPLES = 201
#: A target vertex turning by more than this (deg) is a kink.
KINK_MIN_TURN_DEG = 1.0
#: Share of a path's length whose chord defines its initial direction.
DIRECTION_FRACTION = 0.1
#: Largest share of the traced length on each side of a kink used for its turn.
KINK_WINDOW = 0.2
#: A contact onset within this share of the traced length of a kink coincides with it.
ONSET_TOLERANCE = 0.1
#: Shortest window (share of the traced length) on either side of a kink that gives a turn.
MIN_WINDOW = 1e-3
#: A traced path not longer than this (mm) has not moved (no direction, no turns).
DEGENERATE_LENGTH = 1e-6

#: Thresholds a design must meet to count as tracing its target (the acceptance bar of
#: the synthesis docs): Hausdorff / target length, |direction error| (deg), |length ratio - 1|,
#: |turn error| at a kink (deg).
BAR = {"hausdorff_rel": 0.30, "direction_deg": 30.0, "length_ratio_dev": 0.25, "turn_deg": 15.0}


@dataclass(frozen=True)
class KinkError:
    """The traced path at one kink of the target.

    Attributes
    ----------
    vertex : int
        Index of the kink vertex in the target's points.
    target_fraction : float
        Its position as a fraction of the target length.
    traced_fraction : float
        Fraction of the traced length where its turn is measured: the same as
        ``target_fraction`` (corresponding points).
    distance : float
        Distance from the (anchored) kink vertex to the traced path (mm).
    target_turn, traced_turn, turn_error : float
        Turns (deg, counter-clockwise positive) and traced - target. NaN for a
        degenerate traced path.
    contact_onset : bool or None
        A contact onset lies within the tolerance of ``traced_fraction``; None
        when no onset information was given.
    onset_offset : float
        Signed fraction of the traced length from the kink to the nearest onset
        (NaN if none or unknown).
    """

    vertex: int
    target_fraction: float
    traced_fraction: float
    distance: float
    target_turn: float
    traced_turn: float
    turn_error: float
    contact_onset: bool | None = None
    onset_offset: float = math.nan

    def as_dict(self):
        return dict(self.__dict__)


@dataclass(frozen=True)
class PathError:
    """The designer's path error of one traced path (see the module docstring).

    Attributes
    ----------
    target_length, traced_length : float
        mm.
    hausdorff, mean, pointwise_mean : float
        mm.
    hausdorff_rel, mean_rel, pointwise_mean_rel : float
        The same over the target length (-).
    length_ratio : float
        traced / target length (-).
    direction_error : float
        Initial direction, traced - target (deg, in (-180, 180]); 180 when the
        traced path is degenerate.
    kinks : tuple of KinkError
    degenerate : bool
        The traced path has (almost) no length.
    """

    target_length: float
    traced_length: float
    hausdorff: float
    mean: float
    pointwise_mean: float
    hausdorff_rel: float
    mean_rel: float
    pointwise_mean_rel: float
    length_ratio: float
    direction_error: float
    kinks: tuple = field(default_factory=tuple)
    degenerate: bool = False

    def as_dict(self):
        """Plain dict (kinks as a list of dicts), JSON-ready apart from NaN."""
        out = {k: v for k, v in self.__dict__.items() if k != "kinks"}
        out["kinks"] = [k.as_dict() for k in self.kinks]
        return out

    def meets(self, bar=None):
        """Which criteria of ``bar`` (default :data:`BAR`) this path meets.

        Returns
        -------
        dict
            ``hausdorff``, ``direction``, ``length``, ``kink_turn`` (every kink
            turned within the tolerance, by a traced path that passes within the
            Hausdorff tolerance of it), ``kink_at_contact`` (every kink within
            tolerance *and* at a contact onset; False when onsets are unknown)
            and ``all`` (the first four).
        """
        b = dict(BAR if bar is None else bar)
        # A turn counts only where the traced path actually passes the kink (within the
        # Hausdorff tolerance of it): a port that moves by micrometres "turns" by noise.
        near = b["hausdorff_rel"] * self.target_length
        ok_turn = all(abs(k.turn_error) <= b["turn_deg"] and k.distance <= near for k in self.kinks)
        out = {
            "hausdorff": self.hausdorff_rel <= b["hausdorff_rel"],
            "direction": abs(self.direction_error) <= b["direction_deg"],
            "length": abs(self.length_ratio - 1.0) <= b["length_ratio_dev"],
            "kink_turn": ok_turn and not self.degenerate,
            "kink_at_contact": ok_turn and not self.degenerate and all(k.contact_onset for k in self.kinks),
        }
        out["all"] = out["hausdorff"] and out["direction"] and out["length"] and out["kink_turn"]
        return out


def path_error(traced, target, onset_levels=None, samples=SAMPLES, direction_fraction=DIRECTION_FRACTION,
               kink_window=KINK_WINDOW, onset_tolerance=ONSET_TOLERANCE):
    """The designer's path error of a traced path against a target.

    Parameters
    ----------
    traced : array_like, shape (n+1, 2)
        Output-port positions (mm), undeformed position first (absolute or
        relative: only differences matter).
    target : TargetPath or array_like, shape (q, 2)
        Target displacement path (mm); it is anchored at ``traced[0]``.
    onset_levels : sequence of int, optional
        Indices into ``traced`` of the levels where a contact (a disc or
        self-contact) starts. None: unknown (``contact_onset`` is None).
    samples : int
        Resampling points per path (>= 3).
    direction_fraction, kink_window, onset_tolerance : float
        See the module constants.

    Returns
    -------
    PathError

    Raises
    ------
    ValueError
        For non-finite input, an empty traced path or a degenerate target.
    """
    a = np.asarray(traced, dtype=float).reshape(-1, 2)
    wanted = np.asarray(getattr(target, "points", target), dtype=float).reshape(-1, 2)
    if len(a) == 0 or not (np.all(np.isfinite(a)) and np.all(np.isfinite(wanted))):
        raise ValueError("path_error needs a non-empty, finite traced path and a finite target")
    d = drop_repeated_points(wanted - wanted[0] + a[0])
    length_d = _length(d)
    if length_d <= DEGENERATE_LENGTH:
        raise ValueError(f"target path is degenerate (length {length_d:g} mm)")
    a_clean = drop_repeated_points(a)
    length_a = _length(a_clean)
    degenerate = length_a <= DEGENERATE_LENGTH or len(a_clean) < 2
    rd = resample(d, samples)
    if degenerate:
        dist_d = np.hypot(*(rd - a[0]).T)
        h = float(dist_d.max())
        # The other directed mean is 0: the anchored target starts at the port itself.
        mean = 0.5 * _arc_mean(rd, dist_d)
        pw = float(np.mean(dist_d))
        direction = 180.0
    else:
        ra = resample(a_clean, samples)
        to_d = point_polyline_distance(ra, d)
        to_a = point_polyline_distance(rd, a_clean)
        h = float(max(to_d.max(), to_a.max()))
        mean = 0.5 * (_arc_mean(ra, to_d) + _arc_mean(rd, to_a))
        pw = corresponding_distance(a_clean, d, samples)
        direction = math.degrees(_wrap(initial_direction(a_clean, direction_fraction)
                                       - initial_direction(d, direction_fraction)))
    kinks = tuple(_kink_errors(a_clean, d, degenerate, onset_levels, a, kink_window, onset_tolerance))
    return PathError(length_d, length_a, h, mean, pw, h / length_d, mean / length_d, pw / length_d,
                     length_a / length_d, direction, kinks, degenerate)


def corresponding_distance(traced, target, samples=64):
    """Mean distance (mm) between corresponding points of a traced path and its target.

    Both are resampled to ``samples`` points equally spaced in their own arc length
    and the target is anchored at ``traced[0]``; point i of one is compared with
    point i of the other. A traced path without length counts as its first point.
    This is ``PathError.pointwise_mean`` (at ``samples`` points) without the rest
    of the analysis, for the objective's position term.
    """
    a = drop_repeated_points(np.asarray(traced, dtype=float).reshape(-1, 2))
    wanted = np.asarray(getattr(target, "points", target), dtype=float).reshape(-1, 2)
    rd = resample(drop_repeated_points(wanted - wanted[0] + a[0]), samples)
    ra = resample(a, samples) if _length(a) > DEGENERATE_LENGTH else np.repeat(a[:1], samples, axis=0)
    return float(np.mean(np.hypot(*(ra - rd).T)))


# -- geometry ---------------------------------------------------------------
def curve_gap(a, b, samples=SAMPLES):
    """Hausdorff distance (mm) between two polylines, each sampled at ``samples`` points
    equally spaced in arc length (and its vertices) against the other's segments.

    Parameters
    ----------
    a, b : ndarray, shape (n, 2), (m, 2)
        Traced paths (mm), e.g. the same design's port at two fidelities.
    """
    a, b = drop_repeated_points(np.asarray(a, dtype=float)), drop_repeated_points(np.asarray(b, dtype=float))
    if len(a) < 2 or len(b) < 2:
        return float(np.hypot(*(a[-1] - b[-1]))) if len(a) and len(b) else math.nan
    pa, pb = np.vstack([a, resample(a, samples)]), np.vstack([b, resample(b, samples)])
    return float(max(point_polyline_distance(pa, b).max(), point_polyline_distance(pb, a).max()))


def resample(points, count):
    """``count`` points equally spaced in arc length along a polyline (first and last kept).

    Parameters
    ----------
    points : ndarray, shape (n, 2)
        Vertices with positive-length segments, n >= 2.
    count : int
    """
    s = _arc(points)
    u = np.linspace(0.0, s[-1], count)
    return np.column_stack([np.interp(u, s, points[:, 0]), np.interp(u, s, points[:, 1])])


def point_polyline_distance(points, polyline):
    """Distance (mm) from each point to the nearest point of a polyline.

    Parameters
    ----------
    points : ndarray, shape (m, 2)
    polyline : ndarray, shape (n, 2), n >= 1

    Returns
    -------
    ndarray, shape (m,)
    """
    p = np.asarray(points, dtype=float)[:, None, :]  # (m, 1, 2)
    q = np.asarray(polyline, dtype=float)
    if len(q) == 1:
        return np.hypot(*(p[:, 0, :] - q[0]).T)
    a, b = q[:-1][None], q[1:][None]  # (1, s, 2)
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=2), 1e-300), 0.0, 1.0)
    foot = a + t[..., None] * ab  # (m, s, 2)
    return np.min(np.hypot(*(p - foot).transpose(2, 0, 1)), axis=1)


def initial_direction(points, fraction=DIRECTION_FRACTION):
    """Direction (rad) of the chord from the start to the point at ``fraction`` of the length."""
    return _direction_between(points, 0.0, fraction)


def kink_vertices(points, min_turn_deg=KINK_MIN_TURN_DEG):
    """Interior vertices of a polyline where it turns by more than ``min_turn_deg``."""
    p = drop_repeated_points(np.asarray(points, dtype=float).reshape(-1, 2))
    if len(p) < 3:
        return np.zeros(0, dtype=int)
    psi = np.arctan2(*np.diff(p, axis=0).T[::-1])
    turn = np.abs(_wrap(np.diff(psi)))
    return np.flatnonzero(turn > math.radians(min_turn_deg)) + 1


def _kink_errors(a, d, degenerate, onset_levels, raw, window, tolerance):
    verts = kink_vertices(d)
    s_d = _arc(d)
    fractions = s_d[verts] / s_d[-1]
    length_a = _length(a) if not degenerate else 0.0
    onsets = None
    if onset_levels is not None and not degenerate:
        # Arc-length fraction of each onset level along the traced path (raw levels, so
        # an index counts the solver's levels, repeated points included).
        s_raw = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(raw, axis=0).T))])
        idx = [int(i) for i in onset_levels if 0 <= int(i) < len(raw)]
        onsets = np.array([s_raw[i] / s_raw[-1] for i in idx]) if s_raw[-1] > 0 else np.zeros(0)
    psi = np.arctan2(*np.diff(d, axis=0).T[::-1])
    out = []
    for j, (v, u_d) in enumerate(zip(verts, fractions)):
        target_turn = math.degrees(_wrap(psi[v] - psi[v - 1]))
        if degenerate:
            out.append(KinkError(int(v), float(u_d), math.nan, float(math.hypot(*(d[v] - raw[0]))),
                                 target_turn, math.nan, math.nan, None if onset_levels is None else False))
            continue
        # The traced path is examined at the same fraction of its own length as the kink's
        # on the target (the correspondence of the pointwise distance); the nearest traced
        # point would fail for a rotated copy, whose corner is far from the target's.
        dist, u_a = float(point_polyline_distance(d[v][None], a)[0]), float(u_d)
        lo = fractions[j - 1] if j > 0 else 0.0
        hi = fractions[j + 1] if j + 1 < len(fractions) else 1.0
        # Windows: at most `window` of the traced length, and no further than halfway to a
        # neighbouring kink of the target; a kink nearest an end of the traced path has no turn.
        w_before = min(window, u_a, 0.5 * (u_d - lo) if j > 0 else 1.0)
        w_after = min(window, 1.0 - u_a, 0.5 * (hi - u_d) if j + 1 < len(fractions) else 1.0)
        if min(w_before, w_after) < MIN_WINDOW:
            traced_turn = math.nan
        else:
            traced_turn = math.degrees(_wrap(_direction_between(a, u_a, u_a + w_after)
                                             - _direction_between(a, u_a - w_before, u_a)))
        contact, offset = None, math.nan
        if onsets is not None:
            if len(onsets):
                k = int(np.argmin(np.abs(onsets - u_a)))
                offset = float(onsets[k] - u_a)
                contact = abs(offset) <= tolerance
            else:
                contact = False
        out.append(KinkError(int(v), float(u_d), float(u_a), float(dist), target_turn, traced_turn,
                             traced_turn - target_turn, contact, offset))
    return out


def _direction_between(points, u0, u1):
    """Direction (rad) of the chord between the points at length fractions u0 < u1."""
    s = _arc(points)
    u = np.clip(np.array([u0, u1]), 0.0, 1.0) * s[-1]
    x, y = np.interp(u, s, points[:, 0]), np.interp(u, s, points[:, 1])
    return math.atan2(y[1] - y[0], x[1] - x[0])


def _arc_mean(points, values):
    """Arc-length average of values given at the (equally spaced) points (trapezoidal rule)."""
    s = _arc(points)
    if s[-1] <= 0:
        return float(np.mean(values))
    return float(np.sum(0.5 * (values[1:] + values[:-1]) * np.diff(s)) / s[-1])


def drop_repeated_points(p):
    """Drop points that repeat the previous kept one (round-off tolerance): the rule of
    :func:`campaign.search.objective.clean_path`, which calls this."""
    if len(p) < 2:
        return p.copy()
    tol = 1e-12 * (1.0 + float(np.max(np.abs(p))))
    keep = [0]
    for i in range(1, len(p)):
        if math.hypot(*(p[i] - p[keep[-1]])) > tol:
            keep.append(i)
    return p[keep]


def _arc(points):
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])


def _length(points):
    return float(np.sum(np.hypot(*np.diff(points, axis=0).T))) if len(points) > 1 else 0.0


def _wrap(angle):
    return math.pi - np.mod(math.pi - np.asarray(angle, dtype=float), 2.0 * math.pi) if np.ndim(angle) else \
        math.pi - (math.pi - float(angle)) % (2.0 * math.pi)
