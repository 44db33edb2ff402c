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
* the target's **kinks** (:func:`target_kinks`): a kink is a turn of at least
  ``KINK_MIN_TURN_DEG`` concentrated within ``KINK_STRETCH`` of the target length
  (a corner drawn with one vertex or several, a tight fillet); curvature spread over
  a longer stretch is a curved leg, not a kink;
* per kink: the turn of each path over the *same stretch* (fractions of each path's
  own length), both measured by the same chords over windows of up to
  ``kink_window`` before and after it, and whether a contact onset **causes** it:
  an onset within ``onset_tolerance`` of the stretch across which the traced path
  turns the target's way by at least half the target's turn (chords of up to
  ``KINK_STRETCH`` before and after the onset);
* per **leg** (the stretches between kinks): the net turn of each path over the leg
  (first chord to last chord), so that a straight path does not pass for an arc;
* ``turning_rms``: the root-mean-square difference of the two turning functions
  (tangent direction against normalised arc length, deg), a single number for the
  shape that sees a missing kink as a step.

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
#: Least turn (deg) within one kink stretch that makes a kink.
KINK_MIN_TURN_DEG = 10.0
#: Share of the target length within which a kink's turn is concentrated; turning spread
#: over more than twice this is a curved leg.
KINK_STRETCH = 0.05
#: Share of a path's length whose chord defines its initial direction.
DIRECTION_FRACTION = 0.1
#: Largest share of the traced length on each side of a kink used for its turn.
KINK_WINDOW = 0.2
#: A contact onset within this share of the traced length of a kink's stretch can cause it.
ONSET_TOLERANCE = 0.05
#: Share of the target's turn that the traced path must make across a contact onset that causes a kink.
ONSET_TURN_SHARE = 0.5
#: Least share of the length of a leg whose net turn is compared (shorter legs: no verdict).
MIN_LEG = 0.1
#: Shortest window (share of the traced length) on either side of a kink that gives a turn.
MIN_WINDOW = 1e-3
#: A traced path not longer than this (mm) has not moved (no direction, no turns).
DEGENERATE_LENGTH = 1e-6

#: Thresholds a design must meet to count as tracing its target (the acceptance bar of
#: the synthesis docs): Hausdorff / target length, |direction error| (deg), |length ratio - 1|,
#: |turn error| at a kink (deg).
BAR = {"hausdorff_rel": 0.30, "direction_deg": 30.0, "length_ratio_dev": 0.25, "turn_deg": 15.0,
       "leg_turn_deg": 15.0}


@dataclass(frozen=True)
class Kink:
    """A kink of a target: a turn concentrated in a short stretch of its length.

    Attributes
    ----------
    start, end : float
        Fractions of the target length of its first and last turning vertex
        (equal for a corner drawn with one vertex).
    fraction : float
        The turn-weighted centre of the stretch (fraction of the length).
    turn : float
        The drawn turn: sum of the vertex turns in the stretch (deg, CCW positive).
    vertex : int
        Index (in the target's points without repeats) of the vertex that turns most.
    """

    start: float
    end: float
    fraction: float
    turn: float
    vertex: int


@dataclass(frozen=True)
class KinkError:
    """The traced path at one kink of the target.

    Attributes
    ----------
    vertex : int
        :attr:`Kink.vertex`.
    target_fraction : float
        :attr:`Kink.fraction`.
    traced_fraction : float
        Fraction of the traced length at the kink: the same as ``target_fraction``
        (corresponding points; the stretch is the same fractions of both lengths).
    distance : float
        Distance from the (anchored) kink vertex to the traced path (mm).
    target_turn, traced_turn, turn_error : float
        Turns across the stretch, both by the same chords (deg, counter-clockwise
        positive), and traced - target. For straight legs ``target_turn`` is the
        drawn turn. NaN for a degenerate traced path or a kink at a path end.
    contact_onset : bool or None
        A contact onset causes the kink: it starts within the tolerance of the
        stretch and the traced path turns across it the target's way by at least
        ``ONSET_TURN_SHARE`` of the target's turn. None when no onset information
        was given.
    onset_offset : float
        Signed fraction of the traced length from the kink to the onset taken as its
        cause, else to the nearest onset (NaN if none or unknown).
    onset_turn : float
        Turn of the traced path across that onset (deg; NaN if none or unknown).
    start, end : float
        The kink's stretch (fractions of the length).
    drawn_turn : float
        :attr:`Kink.turn`.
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
    onset_turn: float = math.nan
    start: float = math.nan
    end: float = math.nan
    drawn_turn: float = math.nan

    def as_dict(self):
        return dict(self.__dict__)


@dataclass(frozen=True)
class LegError:
    """The net turn of both paths over one leg (a stretch between kinks, or a path end).

    Attributes
    ----------
    start, end : float
        The compared part of the leg (fractions of each path's own length); a margin
        of ``KINK_STRETCH`` next to a kink is left to the kink.
    target_turn, traced_turn, turn_error : float
        Direction of the last chord minus that of the first (deg; chords over a
        quarter of the part, at most ``DIRECTION_FRACTION``), and traced - target.
        NaN (no verdict) for a part shorter than ``MIN_LEG`` or a degenerate path.
    """

    start: float
    end: float
    target_turn: float
    traced_turn: float
    turn_error: float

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
    legs : tuple of LegError
    turning_rms : float
        Root-mean-square difference of the turning functions (deg); 180 for a
        degenerate traced path.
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
    legs: tuple = field(default_factory=tuple)
    turning_rms: float = math.nan

    def as_dict(self):
        """Plain dict (kinks and legs as lists of dicts), JSON-ready apart from NaN."""
        out = {k: v for k, v in self.__dict__.items() if k not in ("kinks", "legs")}
        out["kinks"] = [k.as_dict() for k in self.kinks]
        out["legs"] = [leg.as_dict() for leg in self.legs]
        return out

    def meets(self, bar=None):
        """Which criteria of ``bar`` (default :data:`BAR`) this path meets.

        Returns
        -------
        dict
            ``hausdorff``, ``direction``, ``length``, ``kink_turn`` (every kink
            turned within the tolerance, by a traced path that passes within the
            Hausdorff tolerance of it), ``legs`` (every leg's net turn within
            ``leg_turn_deg``; a leg too short for a verdict passes),
            ``kink_at_contact`` (every kink within tolerance *and* caused by a
            contact onset; False for a kinked target when onsets are unknown) and
            ``all`` (every one of them).
        """
        b = {**BAR, **({} if bar is None else dict(bar))}
        # A turn counts only where the traced path actually passes the kink (within the
        # Hausdorff tolerance of it): a port that moves by micrometres "turns" by noise.
        near = b["hausdorff_rel"] * self.target_length
        ok_turn = all(abs(k.turn_error) <= b["turn_deg"] and k.distance <= near for k in self.kinks)
        ok_turn = ok_turn and not self.degenerate
        out = {
            "hausdorff": self.hausdorff_rel <= b["hausdorff_rel"],
            "direction": abs(self.direction_error) <= b["direction_deg"],
            "length": abs(self.length_ratio - 1.0) <= b["length_ratio_dev"],
            "kink_turn": ok_turn,
            "legs": not self.degenerate and not any(abs(leg.turn_error) > b["leg_turn_deg"] for leg in self.legs),
            "kink_at_contact": ok_turn and all(k.contact_onset is True for k in self.kinks),
        }
        out["all"] = all(out.values())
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
    found = target_kinks(d)
    onsets = None if onset_levels is None or degenerate else _onset_fractions(a, onset_levels)
    kinks = tuple(_kink_error(a_clean, d, found, j, degenerate, onsets, onset_levels is not None, kink_window,
                              onset_tolerance) for j in range(len(found)))
    legs = tuple(_leg_error(a_clean, d, u0, u1, degenerate) for u0, u1 in _leg_parts(found))
    rms = 180.0 if degenerate else turning_distance(a_clean, d, samples)
    return PathError(length_d, length_a, h, mean, pw, h / length_d, mean / length_d, pw / length_d,
                     length_a / length_d, direction, kinks, degenerate, legs, rms)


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


def target_kinks(points, stretch=KINK_STRETCH, min_turn_deg=KINK_MIN_TURN_DEG):
    """The kinks of a target: turns concentrated in a short stretch of its length.

    A vertex is part of a kink when the turn within ``stretch`` of the length
    centred on it is at least ``min_turn_deg`` (and its own turn has that sign);
    such vertices closer than ``stretch`` to each other form one kink. A group
    spread over more than twice ``stretch`` is a bend of a curved leg, not a kink,
    and so is one whose total turn is below ``min_turn_deg``.

    Parameters
    ----------
    points : array_like, shape (q, 2)
        Target vertices (mm).
    stretch : float
        Share of the target length (-).
    min_turn_deg : float

    Returns
    -------
    tuple of Kink
        In order along the path.
    """
    p = drop_repeated_points(np.asarray(points, dtype=float).reshape(-1, 2))
    if len(p) < 3:
        return ()
    s = _arc(p)
    u = s[1:-1] / s[-1]  # (m,) fractions of the interior vertices
    psi = np.arctan2(*np.diff(p, axis=0).T[::-1])
    turn = _wrap(np.diff(psi))  # (m,) rad
    cum = np.concatenate([[0.0], np.cumsum(turn)])
    windowed = cum[np.searchsorted(u, u + 0.5 * stretch, "right")] - cum[np.searchsorted(u, u - 0.5 * stretch)]
    member = (np.abs(windowed) >= math.radians(min_turn_deg)) & (turn * windowed > 0)
    groups, last = [], None
    for i in np.flatnonzero(member):
        if last is not None and u[i] - u[last] <= stretch and turn[i] * turn[last] > 0:
            groups[-1].append(i)
        else:
            groups.append([i])
        last = i
    out = []
    for g in groups:
        i0, i1 = g[0], g[-1]
        t = turn[i0:i1 + 1]
        if u[i1] - u[i0] > 2.0 * stretch or abs(t.sum()) < math.radians(min_turn_deg):
            continue
        centre = float(np.sum(u[i0:i1 + 1] * np.abs(t)) / np.sum(np.abs(t)))
        out.append(Kink(float(u[i0]), float(u[i1]), centre, math.degrees(float(t.sum())),
                        int(i0 + 1 + np.argmax(np.abs(t)))))
    return tuple(out)


def kink_vertices(points, stretch=KINK_STRETCH, min_turn_deg=KINK_MIN_TURN_DEG):
    """Index of the vertex that turns most in each kink (:func:`target_kinks`) of a polyline
    without repeated points."""
    return np.array([k.vertex for k in target_kinks(points, stretch, min_turn_deg)], dtype=int)


def turning_distance(traced, target, samples=SAMPLES):
    """Root-mean-square difference (deg) of the turning functions of two paths.

    A turning function is the tangent direction against the normalised arc length;
    a kink is a step, a curved leg a ramp. Both paths are resampled to ``samples``
    points; directions are unwrapped along each path and their first difference
    wrapped, so the orientation counts (a designer's path is not free to rotate).

    Parameters
    ----------
    traced, target : ndarray, shape (n, 2), (q, 2)
        Polylines without repeated points, of positive length (mm).
    """
    theta = [np.unwrap(np.arctan2(*np.diff(resample(p, samples), axis=0).T[::-1])) for p in (traced, target)]
    gap = (theta[0] - theta[0][0]) - (theta[1] - theta[1][0]) + _wrap(theta[0][0] - theta[1][0])
    return math.degrees(float(np.sqrt(np.mean(gap**2))))


def _onset_fractions(raw, onset_levels):
    """Arc-length fractions along the traced path of the contact-onset levels (raw levels,
    so an index counts the solver's levels, repeated points included)."""
    s_raw = _arc(raw)
    if s_raw[-1] <= 0:
        return np.zeros(0)
    return np.array([s_raw[int(i)] / s_raw[-1] for i in onset_levels if 0 <= int(i) < len(raw)])


def _kink_windows(kinks, j, window):
    """Chord windows before and after kink j: at most ``window``, no further than a path end
    or halfway to a neighbouring kink's stretch."""
    k = kinks[j]
    before = min(window, k.start, 0.5 * (k.start - kinks[j - 1].end) if j > 0 else 1.0)
    after = min(window, 1.0 - k.end, 0.5 * (kinks[j + 1].start - k.end) if j + 1 < len(kinks) else 1.0)
    return before, after


def _turn_across(points, u0, u1, before, after):
    """Turn (deg) between the chord over [u0 - before, u0] and the chord over [u1, u1 + after]."""
    if min(before, after) < MIN_WINDOW:
        return math.nan
    return math.degrees(_wrap(_direction_between(points, u1, u1 + after)
                              - _direction_between(points, u0 - before, u0)))


def _kink_error(a, d, kinks, j, degenerate, onsets, onsets_known, window, tolerance):
    k = kinks[j]
    dist = float(point_polyline_distance(d[k.vertex][None], a)[0]) if not degenerate else \
        float(math.hypot(*(d[k.vertex] - a[0])))
    before, after = _kink_windows(kinks, j, window)
    # The same chords on both paths, at the same fractions of each one's own length (the
    # correspondence of the pointwise distance): curved legs next to the kink bias both alike.
    target_turn = _turn_across(d, k.start, k.end, before, after)
    common = dict(vertex=k.vertex, target_fraction=k.fraction, distance=dist, target_turn=target_turn,
                  start=k.start, end=k.end, drawn_turn=k.turn)
    if degenerate:
        return KinkError(traced_fraction=math.nan, traced_turn=math.nan, turn_error=math.nan,
                         contact_onset=False if onsets_known else None, **common)
    traced_turn = _turn_across(a, k.start, k.end, before, after)
    cause = _onset_cause(a, k, onsets, target_turn, before, after, tolerance)
    return KinkError(traced_fraction=k.fraction, traced_turn=traced_turn, turn_error=traced_turn - target_turn,
                     **cause, **common)


def _onset_cause(a, kink, onsets, target_turn, before, after, tolerance):
    """``contact_onset``, ``onset_offset`` and ``onset_turn`` of a kink (see :class:`KinkError`)."""
    if onsets is None:
        return {"contact_onset": None}
    if len(onsets) == 0:
        return {"contact_onset": False}
    near = [u for u in onsets if kink.start - tolerance <= u <= kink.end + tolerance]
    # Short chords at the onset (at most one kink stretch): the direction must change there,
    # not somewhere within the kink's longer windows (e.g. before the contact started).
    span = KINK_STRETCH
    turns = [_turn_across(a, u, u, min(before, u, span), min(after, 1.0 - u, span)) for u in near]
    aligned = [t * math.copysign(1.0, target_turn) if math.isfinite(t) and math.isfinite(target_turn) else -math.inf
               for t in turns]
    if near:
        best = int(np.argmax(aligned))
        causes = aligned[best] >= ONSET_TURN_SHARE * abs(target_turn)
        return {"contact_onset": bool(causes), "onset_offset": float(near[best] - kink.fraction),
                "onset_turn": float(turns[best])}
    nearest = float(onsets[int(np.argmin(np.abs(onsets - kink.fraction)))])
    return {"contact_onset": False, "onset_offset": nearest - kink.fraction}


def _leg_parts(kinks):
    """Compared part (u0, u1) of each leg: the stretches between kinks, less a margin of
    ``KINK_STRETCH`` next to a kink (left to the kink's own measure)."""
    ends = [0.0] + [x for k in kinks for x in (k.start - KINK_STRETCH, k.end + KINK_STRETCH)] + [1.0]
    return [(ends[i], ends[i + 1]) for i in range(0, len(ends), 2)]


def _leg_error(a, d, u0, u1, degenerate):
    if degenerate or u1 - u0 < MIN_LEG:
        return LegError(u0, u1, math.nan, math.nan, math.nan)
    part = min(DIRECTION_FRACTION, 0.25 * (u1 - u0))

    def net_turn(p):
        return math.degrees(_wrap(_direction_between(p, u1 - part, u1) - _direction_between(p, u0, u0 + part)))

    target, traced = net_turn(d), net_turn(a)
    return LegError(u0, u1, target, traced, traced - target)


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
