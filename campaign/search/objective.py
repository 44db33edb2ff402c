"""Path-generation objective: Fourier shape descriptors, length, orientation, volume.

The objective compares the output-port path traced by a candidate with a
prescribed target path (Kumar, Sauer, Saxena 2016, Eqs. 9-12):

    f = la*sum_n (a_dn - a_an)^2 + lb*sum_n (b_dn - b_an)^2
        + lL*(L_d - L_a)^2 + lt*wrap(theta_d - theta_a)^2 + lv*max(0, V - V*)
        + lp*mean_i |alpha(s_i) - delta(s_i)| / L_d + lk*rms_s |theta_a(s) - theta_d(s)|

The last two terms are not the paper's (their weights are 0 in the paper's
objective). The position term is the mean distance between corresponding points
of the two paths, both resampled by arc length, the target anchored at the
undeformed port: the FSD terms are blind to position and rotation; this term is
not. The turning term is the root-mean-square difference of the turning functions
(tangent direction against normalised arc length, rad): a kink is a step there, so
a missed kink costs in proportion to its angle, a shallow one too. With
``relative_length`` the length term is lL*((L_d - L_a)/L_d)^2, so that every term is
relative to the target's size: the same relative error costs the same on a 2 mm and
an 8 mm target.

Both paths are open polylines. Their descriptors are the exact Fourier integrals
of the normalised cumulative angular function, which for an open path include a
net-turning term that the paper's Eq. 9 drops (see :func:`shape_descriptors` and
docs/synthesis.md section 1). Nothing here knows about the FE solver: the rule that
maps an analysis result to a score or a rejection is :func:`score_result`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from solver.inputs.errors import InputError

#: Status of a scored candidate; every other status is a rejection.
CONVERGED = "converged"
#: Rejection status: analysis converged but the path or volume held NaN/inf.
NON_FINITE = "non_finite"
#: Rejection status: analysis says converged but the path stops short of full load.
INCOMPLETE_PATH = "incomplete_path"

#: A path counts as having reached full load when its last load factor is >= 1 - this.
FULL_LOAD_TOLERANCE = 1e-9
#: Analysis statuses whose converged levels are a valid path up to where the stepping gave up:
#: with ``best_prefix`` their best prefix is scored (a timeout is left out: the wall clock
#: would decide the prefix).
PREFIX_STATUSES = ("not_converged", "inverted_element", "singular_system", "contact_not_converged",
                   "contact_chattering")


@dataclass(frozen=True)
class ObjectiveWeights:
    """Weights and discretisation settings of the objective.

    Attributes
    ----------
    lambda_a, lambda_b : float
        Weights of the cosine / sine descriptor errors (-), paper: 30 each.
    lambda_length : float
        Weight of the squared length error (1/mm^2), paper: 1.
    lambda_orientation : float
        Weight of the squared initial-orientation error (1/rad^2), paper: 0.1.
    lambda_volume : float
        Weight of the volume-fraction excess (-), paper: 15.
    volume_target : float
        Permitted volume fraction V* (-), paper: 0.30.
    harmonics : int
        Number of harmonics N in each descriptor sum (paper: not stated; 10).
    resample : int or None
        Number of points both paths are resampled to, equally spaced in arc
        length; ``None`` uses the de-duplicated vertices as given.
    net_turning : bool
        Use the exact open-path integral (True, default) or the paper's Eq. 9
        literally (False), which omits the net-turning term.
    degenerate_length : float
        A path whose length is at most this (mm) is degenerate: it has no shape
        and no orientation (see :func:`objective_terms`).
    lambda_position : float
        Weight of the position term (-): mean distance between corresponding
        points of the resampled paths over the target length. Paper: 0 (absent).
    position_samples : int
        Points both paths are resampled to for the position term.
    lambda_turning : float
        Weight of the turning term (1/rad): RMS difference of the turning functions
        (:func:`campaign.search.path_error.turning_distance`). Paper: 0 (absent). With
        ``shape_coverage`` it is blended like the shape terms, towards the term of a
        straight segment in the target's initial direction.
    relative_length : bool
        Length term on the relative length error ((L_d - L_a)/L_d)^2 instead of the
        paper's (L_d - L_a)^2 in mm^2; ``lambda_length`` is then dimensionless.
    best_prefix : bool or str
        True: score the prefix of the traced path (up to a converged level) that
        scores best, and of an analysis that gave up part-way (:data:`PREFIX_STATUSES`)
        the best prefix of what it traced; ``"failed"``: only the latter (a converged
        analysis is scored whole); the design's load becomes the load where the scored
        prefix ends (:func:`score_result`). Paper: False.
    prefix_min_load : float
        Shortest prefix scored, as a fraction of the design's load (-).
    shape_coverage : float
        Fraction kappa of the target length (-) below which the shape terms count
        only in part: with coverage c = min(1, L_a / (kappa L_d)) each shape term s
        becomes c s + (1 - c) max(s, s_line), s_line being the term of a straight
        segment. A path much shorter than the target has a shape that says little
        (its FSDs are scale-free), so until the port travels kappa of the target
        length, a longer path of the same shape scores better and a tiny path
        cannot beat a straight line on shape. Paper: 0 (off).
    """

    lambda_a: float = 30.0
    lambda_b: float = 30.0
    lambda_length: float = 1.0
    lambda_orientation: float = 0.1
    lambda_volume: float = 15.0
    volume_target: float = 0.30
    harmonics: int = 10
    resample: int | None = 64
    net_turning: bool = True
    degenerate_length: float = 1e-6
    lambda_position: float = 0.0
    position_samples: int = 64
    shape_coverage: float = 0.0
    lambda_turning: float = 0.0
    relative_length: bool = False
    best_prefix: bool | str = False
    prefix_min_load: float = 0.25

    @classmethod
    def designer(cls):
        """The designer's objective: the paper's terms plus position and a calibrated
        orientation weight (docs/synthesis.md, section 1.8)."""
        return cls(**DESIGNER_WEIGHTS)

    @classmethod
    def from_mapping(cls, data, source=None, field="objective"):
        """Build from a config mapping; every key is optional and named as the attribute.

        ``preset: paper`` (the default) or ``preset: designer`` chooses the base
        weights that the other keys override; the plain strings ``paper`` and
        ``designer`` are the same as ``{preset: ...}``.

        Raises
        ------
        InputError
            For unknown keys, non-numbers, negative weights, ``volume_target``
            outside [0, 1], ``harmonics`` < 1 or ``resample`` < 3.
        """
        if data is None:
            return cls()
        if isinstance(data, str):
            data = {"preset": data}
        if not isinstance(data, dict):
            raise InputError(field, "must be a mapping of objective settings (or paper / designer)", source)
        known = set(cls.__dataclass_fields__) | {"preset"}
        unknown = sorted(set(map(str, data)) - known)
        if unknown:
            raise InputError(f"{field}.{unknown[0]}", f"unknown key (allowed: {', '.join(sorted(known))})", source)
        preset = data.get("preset", "paper")
        if preset not in OBJECTIVE_PRESETS:
            raise InputError(f"{field}.preset", f"must be one of {', '.join(OBJECTIVE_PRESETS)}, got {preset!r}",
                             source)
        values = dict(OBJECTIVE_PRESETS[preset])
        for key in ("lambda_a", "lambda_b", "lambda_length", "lambda_orientation", "lambda_volume",
                    "lambda_position", "lambda_turning"):
            if key in data:
                values[key] = _number(data[key], f"{field}.{key}", source, minimum=0.0)
        if "volume_target" in data:
            values["volume_target"] = _number(data["volume_target"], f"{field}.volume_target", source, 0.0, 1.0)
        if "shape_coverage" in data:
            values["shape_coverage"] = _number(data["shape_coverage"], f"{field}.shape_coverage", source, 0.0, 1.0)
        if "degenerate_length" in data:
            values["degenerate_length"] = _number(data["degenerate_length"], f"{field}.degenerate_length", source, 0.0)
        if "harmonics" in data:
            values["harmonics"] = _integer(data["harmonics"], f"{field}.harmonics", source, 1, 1000)
        if "position_samples" in data:
            values["position_samples"] = _integer(data["position_samples"], f"{field}.position_samples", source,
                                                  3, 100_000)
        if "resample" in data:
            if data["resample"] is None:
                values["resample"] = None
            else:
                values["resample"] = _integer(data["resample"], f"{field}.resample", source, 3, 100_000)
        if "prefix_min_load" in data:
            values["prefix_min_load"] = _number(data["prefix_min_load"], f"{field}.prefix_min_load", source,
                                                1e-3, 1.0)
        if "best_prefix" in data:
            if not (isinstance(data["best_prefix"], bool) or data["best_prefix"] == "failed"):
                raise InputError(f"{field}.best_prefix", f"must be true, false or failed, got {data['best_prefix']!r}",
                                 source)
            values["best_prefix"] = data["best_prefix"]
        for key in ("net_turning", "relative_length"):
            if key in data:
                if not isinstance(data[key], bool):
                    raise InputError(f"{field}.{key}", f"must be true or false, got {data[key]!r}", source)
                values[key] = data[key]
        return cls(**values)


@dataclass(frozen=True)
class PathDescriptors:
    """Fourier shape descriptors of one open path.

    Attributes
    ----------
    a : ndarray, shape (N,)
        Cosine coefficients a_n = (1/pi) int phi*(t) cos(nt) dt, n = 1..N (rad).
    b : ndarray, shape (N,)
        Sine coefficients b_n = (1/pi) int phi*(t) sin(nt) dt, n = 1..N (rad).
    length : float
        Arc length of the path (mm).
    orientation : float
        Direction of the first (resampled) segment from the +x axis (rad, in
        (-pi, pi]); 0.0 when ``degenerate``.
    degenerate : bool
        The path is shorter than the degenerate length: ``a``, ``b`` are those
        of a straight segment and ``orientation`` is meaningless.
    """

    a: np.ndarray
    b: np.ndarray
    length: float
    orientation: float
    degenerate: bool = False


@dataclass(frozen=True)
class ObjectiveTerms:
    """The weighted terms of the objective and their sum (all finite, >= 0).

    Attributes
    ----------
    shape_a, shape_b : float
        lambda_a * sum (a_d - a_a)^2 and lambda_b * sum (b_d - b_a)^2.
    length : float
        lambda_L * (L_d - L_a)^2.
    orientation : float
        lambda_theta * wrap(theta_d - theta_a)^2, the difference wrapped to (-pi, pi].
    volume : float
        lambda_v * max(0, V - V*).
    total : float
        Sum of the terms.
    degenerate : bool
        The actual path was degenerate (scored by the documented penalty rule).
    position : float
        lambda_p * (mean distance of corresponding points) / L_d; 0 when not weighted.
    position_weighted : bool
        lambda_p > 0 (then ``position`` is one of the terms in :meth:`as_dict`).
    turning : float
        lambda_k * RMS turning-function difference (rad); 0 when not weighted.
    turning_weighted : bool
        lambda_k > 0 (then ``turning`` is one of the terms in :meth:`as_dict`).
    load_fraction : float
        Fraction of the design's load where the scored path ends (1: the whole path;
        below 1 only with ``best_prefix``). Not a term.
    levels : int or None
        Levels of the traced path that were scored (None: all).
    """

    shape_a: float
    shape_b: float
    length: float
    orientation: float
    volume: float
    total: float
    degenerate: bool = False
    position: float = 0.0
    position_weighted: bool = False
    turning: float = 0.0
    turning_weighted: bool = False
    load_fraction: float = 1.0
    levels: int | None = None

    def as_dict(self):
        """The float terms as a plain dict (``degenerate`` is left out; ``position`` only
        when it is weighted, so the paper's objective keeps its five terms)."""
        out = {
            "shape_a": self.shape_a,
            "shape_b": self.shape_b,
            "length": self.length,
            "orientation": self.orientation,
            "volume": self.volume,
        }
        if self.position_weighted:
            out["position"] = self.position
        if self.turning_weighted:
            out["turning"] = self.turning
        out["total"] = self.total
        return out


#: Weights of the designer's objective, chosen by measurement (docs/synthesis.md section 1.8).
DESIGNER_WEIGHTS = {"lambda_position": 30.0, "lambda_orientation": 1.0, "shape_coverage": 0.5}

#: Named bases of ``objective:`` (``preset``); the paper's is the dataclass default.
OBJECTIVE_PRESETS = {"paper": {}, "designer": DESIGNER_WEIGHTS}


def wrap_angle(angle):
    """Wrap angles (rad) to (-pi, pi]; works element-wise on arrays."""
    return math.pi - np.mod(math.pi - np.asarray(angle, dtype=float), 2.0 * math.pi)


def clean_path(points):
    """Drop repeated points so that every remaining segment has positive length.

    Parameters
    ----------
    points : array_like, shape (n, 2)
        Polyline vertices (mm), finite.

    Returns
    -------
    ndarray, shape (p, 2)
        The vertices, first one always kept, later ones only if they are farther
        than a round-off tolerance from the previous kept vertex. ``p >= 1``
        unless the input is empty.
    """
    # Segments shorter than the coordinates' round-off scale carry no direction
    # information, only noise; the designer's path error drops them by the same rule.
    from campaign.search.path_error import drop_repeated_points

    return drop_repeated_points(np.asarray(points, dtype=float).reshape(-1, 2))


def resample_by_arc_length(points, count):
    """Points equally spaced in arc length along a polyline.

    Parameters
    ----------
    points : array_like, shape (n, 2)
        Vertices with positive-length segments (see :func:`clean_path`), n >= 2.
    count : int
        Number of output points, >= 2. The first and last vertices are kept.

    Returns
    -------
    ndarray, shape (count, 2)
    """
    p = np.asarray(points, dtype=float)
    seg = np.hypot(*np.diff(p, axis=0).T)  # (n-1,)
    s = np.concatenate([[0.0], np.cumsum(seg)])  # (n,) arc length at vertices
    u = np.linspace(0.0, s[-1], count)  # (count,)
    return np.column_stack([np.interp(u, s, p[:, 0]), np.interp(u, s, p[:, 1])])


def shape_descriptors(points, harmonics=10, resample=64, net_turning=True, degenerate_length=1e-6):
    """Fourier shape descriptors of an open polyline.

    With segment directions psi_i, turning angles dphi_k = wrap(psi_{k+1} - psi_k)
    at the interior vertices k = 1..M-1, arc lengths l_k and t_k = 2 pi l_k / L
    (each path normalised by its own length L), the exact integrals of
    phi*(t) = phi(L t / 2pi) + t over [0, 2 pi] are::

        a_n = -(1/(n pi)) sum_k dphi_k sin(n t_k)
        b_n =  (1/(n pi)) sum_k dphi_k (cos(n t_k) - 1) - 2/n

    ``net_turning=False`` gives the paper's Eq. 9 instead,
    b_n = (1/(n pi)) sum_k dphi_k cos(n t_k), which equals the integral only for
    closed curves (net turning -2 pi).

    Parameters
    ----------
    points : array_like, shape (n, 2)
        Path vertices in order (mm), finite.
    harmonics : int
        N, number of coefficients per family.
    resample : int or None
        Resample to this many points equally spaced in arc length first.
    net_turning : bool
        Include the open-path net-turning term (see above).
    degenerate_length : float
        Paths not longer than this (mm) are reported as degenerate.

    Returns
    -------
    PathDescriptors
    """
    n = np.arange(1, harmonics + 1, dtype=float)[:, None]  # (N, 1)
    p = clean_path(points)
    length = float(np.sum(np.hypot(*np.diff(p, axis=0).T))) if len(p) >= 2 else 0.0
    if length <= degenerate_length or len(p) < 2:
        # A point has no shape: use the descriptors of a straight segment so
        # that the shape terms stay finite and meaningful (see objective_terms).
        b = -2.0 / n[:, 0] if net_turning else np.zeros(harmonics)
        return PathDescriptors(np.zeros(harmonics), b, length, 0.0, True)
    if resample is not None:
        p = resample_by_arc_length(p, resample)
    d = np.diff(p, axis=0)  # (M, 2) segment vectors
    seg = np.hypot(d[:, 0], d[:, 1])  # (M,)
    psi = np.arctan2(d[:, 1], d[:, 0])  # (M,) segment directions
    dphi = wrap_angle(np.diff(psi))  # (M-1,) turning at interior vertices
    t = 2.0 * math.pi * np.cumsum(seg)[:-1] / np.sum(seg)  # (M-1,)
    a = -np.sum(dphi * np.sin(n * t), axis=1) / (n[:, 0] * math.pi)  # (N,)
    if net_turning:
        b = np.sum(dphi * (np.cos(n * t) - 1.0), axis=1) / (n[:, 0] * math.pi) - 2.0 / n[:, 0]
    else:
        b = np.sum(dphi * np.cos(n * t), axis=1) / (n[:, 0] * math.pi)
    return PathDescriptors(a, b, length, float(wrap_angle(psi[0])), False)


def objective_terms(path, target, volume_fraction, weights=None):
    """Weighted objective terms of an actual path against a target path.

    Parameters
    ----------
    path : array_like, shape (n, 2)
        Actual output-port path (mm), undeformed position first. Translation
        does not matter.
    target : TargetPath or array_like, shape (q, 2)
        Prescribed path (mm), anything with a ``points`` attribute or the points.
    volume_fraction : float
        Solid area over design-region area of the candidate (-).
    weights : ObjectiveWeights, optional
        Defaults to the paper's weights with 10 harmonics and 64 points.

    Returns
    -------
    ObjectiveTerms
        All terms finite. A degenerate actual path (no length, e.g. an output
        port that did not move, or all points repeated) is scored as a straight
        segment of its length with the largest orientation error
        lambda_theta * pi^2 and ``degenerate=True``: a finite penalty that is
        never better than moving in the target's initial direction.

    Raises
    ------
    ValueError
        If the path, target or volume fraction holds NaN or inf, or the target
        is itself degenerate. Non-finite analysis output is a rejection decided
        by :func:`score_result`, not a score.
    """
    w = ObjectiveWeights() if weights is None else weights
    actual = np.asarray(path, dtype=float).reshape(-1, 2)
    wanted = np.asarray(getattr(target, "points", target), dtype=float).reshape(-1, 2)
    if not (np.all(np.isfinite(actual)) and np.all(np.isfinite(wanted)) and math.isfinite(volume_fraction)):
        raise ValueError("objective_terms needs finite path, target and volume fraction")
    kw = dict(harmonics=w.harmonics, resample=w.resample, net_turning=w.net_turning,
              degenerate_length=w.degenerate_length)
    dd = shape_descriptors(wanted, **kw)
    if dd.degenerate:
        raise ValueError(f"target path is degenerate (length {dd.length:g} mm)")
    da = shape_descriptors(actual, **kw)
    shape_a = w.lambda_a * float(np.sum((dd.a - da.a) ** 2))
    shape_b = w.lambda_b * float(np.sum((dd.b - da.b) ** 2))
    if w.shape_coverage > 0:
        shape_a, shape_b = _covered_shape_terms(shape_a, shape_b, dd, da.length, w, kw)
    length = w.lambda_length * ((dd.length - da.length) / (dd.length if w.relative_length else 1.0)) ** 2
    dtheta = math.pi if da.degenerate else float(wrap_angle(dd.orientation - da.orientation))
    orientation = w.lambda_orientation * dtheta**2
    volume = w.lambda_volume * max(0.0, float(volume_fraction) - w.volume_target)
    total = shape_a + shape_b + length + orientation + volume
    position = 0.0
    if w.lambda_position > 0:
        from campaign.search.path_error import corresponding_distance

        position = w.lambda_position * corresponding_distance(actual, wanted, w.position_samples) / dd.length
        total += position
    turning = 0.0
    if w.lambda_turning > 0:
        turning = w.lambda_turning * _turning_gap(actual, wanted, da.degenerate, w.position_samples)
        if w.shape_coverage > 0:
            turning = _covered_turning_term(turning, wanted, dd, da.length, w)
        total += turning
    return ObjectiveTerms(shape_a, shape_b, length, orientation, volume, total, da.degenerate, position,
                          w.lambda_position > 0, turning, w.lambda_turning > 0)


def _covered_turning_term(turning, wanted, target, traced_length, w):
    """The turning term blended towards max(term, a straight segment's term) for a path
    shorter than ``shape_coverage`` of the target, as the shape terms are: the turning
    function of a port that barely moves is noise, and must not beat a straight line
    in the target's initial direction."""
    coverage = min(1.0, traced_length / (w.shape_coverage * target.length))
    if coverage >= 1.0:
        return turning
    p = clean_path(wanted)
    line = np.array([p[0], p[0] + target.length * np.array([math.cos(target.orientation),
                                                             math.sin(target.orientation)])])
    line_term = w.lambda_turning * _turning_gap(line, p, False, w.position_samples)
    return coverage * turning + (1.0 - coverage) * max(turning, line_term)


def _turning_gap(actual, wanted, degenerate, samples):
    """RMS difference of the turning functions (rad); pi for a degenerate path (no direction
    anywhere: the largest error, as the orientation term's rule)."""
    if degenerate:
        return math.pi
    from campaign.search.path_error import turning_distance

    return math.radians(turning_distance(clean_path(actual), clean_path(wanted), samples))


def _covered_shape_terms(shape_a, shape_b, wanted, traced_length, w, kw):
    """Shape terms blended towards max(term, straight segment's term) for a path
    shorter than ``shape_coverage`` of the target (see :class:`ObjectiveWeights`)."""
    coverage = min(1.0, traced_length / (w.shape_coverage * wanted.length))
    if coverage >= 1.0:
        return shape_a, shape_b
    line = shape_descriptors(np.array([[0.0, 0.0], [wanted.length, 0.0]]), **kw)
    line_a = w.lambda_a * float(np.sum((wanted.a - line.a) ** 2))
    line_b = w.lambda_b * float(np.sum((wanted.b - line.b) ** 2))
    return (coverage * shape_a + (1.0 - coverage) * max(shape_a, line_a),
            coverage * shape_b + (1.0 - coverage) * max(shape_b, line_b))


def score_result(result, target, weights=None):
    """Apply the rejection rules and score one analysis result.

    Parameters
    ----------
    result : object
        Anything with ``status`` (a str or str-enum), ``path`` (n+1, 2) mm,
        ``load_factors`` (n+1,) and ``volume_fraction`` -- e.g. a
        ``solver.inputs.result.Result``.
    target : TargetPath or array_like, shape (q, 2)
    weights : ObjectiveWeights, optional

    Returns
    -------
    status : str
        ``"converged"`` when scored; otherwise the rejection status: the
        analysis status itself, ``"incomplete_path"`` (claims convergence but the
        last load factor is below 1) or ``"non_finite"``. With ``best_prefix`` an
        analysis of :data:`PREFIX_STATUSES` that converged at least to
        ``prefix_min_load`` is scored on what it traced.
    objective : float or None
        Total objective when scored, else None.
    terms : ObjectiveTerms or None
        With ``best_prefix``, ``terms.load_fraction`` and ``terms.levels`` say where
        the scored prefix ends: the lowest objective over the prefixes that end at a
        converged level at or above ``prefix_min_load`` (ties: the longest).
    """
    w = ObjectiveWeights() if weights is None else weights
    status = str(getattr(result.status, "value", result.status))
    factors = np.asarray(result.load_factors, dtype=float).ravel()
    prefix = w.best_prefix and status in PREFIX_STATUSES
    if status != CONVERGED and not prefix:
        return status, None, None
    if len(factors) == 0 or not np.all(np.isfinite(factors)):
        return (INCOMPLETE_PATH if status == CONVERGED else status), None, None
    if status == CONVERGED and factors[-1] < 1.0 - FULL_LOAD_TOLERANCE:
        return INCOMPLETE_PATH, None, None
    path = np.asarray(result.path, dtype=float).reshape(-1, 2)
    vf = float(result.volume_fraction)
    if not (np.all(np.isfinite(path)) and math.isfinite(vf)):
        return NON_FINITE, None, None
    if not w.best_prefix or (w.best_prefix == "failed" and status == CONVERGED):
        terms = objective_terms(path, target, vf, w)
    else:
        terms = _best_prefix_terms(path[:len(factors)], factors, target, vf, w)
        if terms is None:
            return status, None, None
    if not math.isfinite(terms.total):  # cannot happen for finite input; kept as a guard
        return NON_FINITE, None, None
    return CONVERGED, terms.total, terms


def _best_prefix_terms(path, factors, target, volume_fraction, w):
    """Terms of the best-scoring prefix ending at a level at or above ``prefix_min_load``
    (None when no level reaches it)."""
    from dataclasses import replace

    levels = [k for k in range(1, len(factors)) if factors[k] >= w.prefix_min_load - FULL_LOAD_TOLERANCE]
    best = None
    for k in levels:
        terms = objective_terms(path[:k + 1], target, volume_fraction, w)
        if best is None or terms.total <= best[1].total:
            best = (k, terms)
    if best is None:
        return None
    k, terms = best
    return replace(terms, load_fraction=float(factors[k]), levels=k + 1)


def _number(value, field, source, minimum=None, maximum=None):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(field, f"must be a finite number, got {value!r}", source)
    if minimum is not None and value < minimum:
        raise InputError(field, f"must be >= {minimum}, got {value}", source)
    if maximum is not None and value > maximum:
        raise InputError(field, f"must be <= {maximum}, got {value}", source)
    return float(value)


def _integer(value, field, source, minimum, maximum):
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(field, f"must be an integer, got {value!r}", source)
    if not minimum <= value <= maximum:
        raise InputError(field, f"must be in [{minimum}, {maximum}], got {value}", source)
    return int(value)
