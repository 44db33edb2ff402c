"""Accuracy-cost study: what each fidelity setting costs in time and in error.

The study (``ccm-campaign accuracy``, ``docs/accuracy.md``) analyses a fixed,
seeded set of designs (:func:`study_designs`: parents from several random
families, some with active contact, each with one mutant, as a hill climber would
compare them) at many settings (:func:`sweep_settings`) and compares each with a
converged reference (:data:`REFERENCE`):

* **path error** of a design: the Hausdorff distance between its traced output
  path and the reference's, both taken as curves (polylines through every converged
  level, relative to their first point), over the reference path's length
  (:func:`curve_distance`); so a turn between two load levels that one polyline
  cuts short counts. The former metric, the distance at the load factors both share
  (:func:`level_error`), is kept as *level error*: it cannot see between levels;
* **objective error**: |f - f_ref| / |f_ref| of the campaign objective
  (:func:`campaign.search.objective.score_result`) against every target of
  ``configs/targets``, and the same per term (shape a, shape b, length,
  orientation, and the shape sum a + b the search mostly trades on), since the
  total is dominated by the length and volume terms;
* **designer error**: the change of the designer's path error (Hausdorff distance
  to the target over the target length, :func:`campaign.search.path_error.path_error`);
* **ranking**: Kendall tau-b between the objectives of all designs and the
  reference's (per target, then averaged), and **pair agreement**: the share of
  (parent, mutant, target) triples in which the better of the two stays the better,
  the comparison a hill climber makes at every step. A failed analysis (any status
  but converged) counts as the worst objective, as the climber rejects it;
* **time** per analysis: median and p90 over the designs of ``timings["total"]``.

Mesh resolution (the same physical region with k times finer cells) and the
number of smoothing passes change the model, not only its discretisation: they
are measured against their own references and kept off the Pareto front.
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from dataclasses import asdict, dataclass, field

import numpy as np

#: Fidelity presets (the scene's ``fidelity`` keys), chosen by :data:`PRESET_RULES` and
#: the robustness stage from ``ccm-campaign accuracy`` on the paper scene (23 designs;
#: 226 sweep designs for robustness; docs/accuracy.md, whose saved report
#: docs/figures/accuracy.json tests/test_accuracy.py checks against them). Median CPU s
#: per analysis / p90 curve distance / Kendall tau / pair agreement: draft (12 points,
#: 5 plain steps) 0.103 / 1.2e-2 / 0.983 / 0.985, standard (the same with a 5 deg turn
#: tolerance) 0.112 / 9.7e-3 / 0.993 / 0.985, paper (25 plain points, 10 steps, 5 deg)
#: 0.274 / 9.8e-4 / 0.997 / 1.000. Every faster draft candidate (3 points; 6 points plain or
#: with 5 plain steps) fails a sweep design.
#: The named presets live with the solver, which reads them for ``fidelity.preset``.
from solver.inputs.presets import PRESETS  # noqa: E402
#: The preset the measurements justify as the scene default.
DEFAULT_PRESET = "standard"

#: Scene changes of the converged reference of the numerical settings.
REFERENCE = {
    "fidelity": {"quadrature": 25, "gradient_correction": True, "load_steps": 80, "residual_tol": 1e-12,
                 "max_newton_iterations": 50, "turn_tol": 1.0},
    "contact": {"penetration_tol": 1e-5, "multiplier_tol": 1e-4, "max_augmentations": 100, "onset_tol": 0.01},
    "limits": {"max_increments": 20_000},
}
#: Preset rules: the numerical settings with no failure whose p90 path (curve) error,
#: median objective error, p90 shape-term error (shape a + shape b), mean Kendall tau
#: and pair agreement meet these bounds.
PRESET_RULES = {
    "draft": {"path_error_p90": 0.10, "objective_error_median": 1e-2, "shape_error_p90": 0.20,
              "kendall_tau": 0.90, "pair_agreement": 0.95},
    "standard": {"path_error_p90": 0.02, "objective_error_median": 1e-3, "shape_error_p90": 0.05,
                 "kendall_tau": 0.98, "pair_agreement": 0.98},
    "paper": {"path_error_p90": 1e-3, "objective_error_median": 1e-4, "shape_error_p90": 0.01,
              "kendall_tau": 0.99, "pair_agreement": 1.0},
}
#: Settings within this fraction of the fastest one that meets a rule count as
#: equally fast (time per analysis repeats to about +-15 % on a shared machine);
#: of those the most accurate is chosen.
TIME_RESOLUTION = 0.15
#: Turn tolerances (deg) of the traced path the study sweeps (0: no turn control) ...
TURN_TOLS = (0.0, 20.0, 10.0, 5.0, 2.5)
#: ... on these (quadrature, gradient correction, load steps): the former presets and
#: the fastest setting the former draft rule rejected.
TURN_BASES = ((3, True, 5), (3, True, 10), (12, True, 5), (25, False, 10))
#: Groups whose settings change the model (own reference, not on the Pareto front).
MODEL_GROUPS = ("smoothing", "mesh")
#: Groups that are not candidates for the front and the presets.
EXCLUDED_GROUPS = MODEL_GROUPS + ("reference",)
#: An analysis of the study gets this wall-clock budget (s).
STUDY_DEADLINE = 600.0
#: Paths shorter than this (mm) have no meaningful relative error.
MIN_PATH_LENGTH = 1e-9
#: Points equally spaced in arc length (besides the vertices) at which
#: :func:`curve_distance` samples each path.
CURVE_SAMPLES = 400
#: Objective terms smaller than this are compared in absolute terms (their relative
#: error would be round-off over round-off).
MIN_TERM = 1e-9


@dataclass(frozen=True)
class Setting:
    """One point of the study: scene changes (``Scene.with_changes`` keywords)."""

    group: str
    label: str
    changes: dict = field(default_factory=dict, hash=False)

    def scene(self, base):
        return base.with_changes(**self.changes) if self.changes else base


@dataclass
class Run:
    """Results of one setting on every design: per design a dict of what the metrics need."""

    setting: Setting
    outcomes: list


# -- presets -----------------------------------------------------------------------


def preset(name):
    """A copy of the fidelity keys of preset ``name`` (``draft``, ``standard``, ``paper``)."""
    if name not in PRESETS:
        raise KeyError(f"unknown fidelity preset {name!r} (one of {', '.join(PRESETS)})")
    return dict(PRESETS[name])


def with_preset(scene, name):
    """``scene`` with the fidelity section of preset ``name``."""
    return scene.with_changes(fidelity=preset(name))


# -- the designs ---------------------------------------------------------------------


def study_designs(scene, space, seed=2016, parents=(4, 4, 4), mutants_per_parent=1, max_draws=3000,
                  progress=None):
    """The study's designs: parents of three families, each with its mutants.

    Parameters
    ----------
    scene : Scene
    space : DesignSpace
    seed : int
    parents : tuple of int
        Parents from the ``mutation``, ``sparse`` and ``discs`` families; the
        ``discs`` parents must touch a disc.
    mutants_per_parent : int
        Single mutations of each parent that also converge.
    progress : callable, optional
        ``progress(message)``.

    Returns
    -------
    designs : list of Design
    labels : list of str
    pairs : list of (int, int)
        (parent index, mutant index) into ``designs``.
    """
    from solver import analyze

    from campaign.studies.random_designs import feasible_samples, mutants

    def moving(result):
        return result.ok and _length(result.path - result.path[0]) > MIN_PATH_LENGTH

    def touching(result):
        return moving(result) and any(np.any(lvl.active) for lvl in result.contact)

    designs, labels, pairs = [], [], []
    for kind, count, accept in zip(("mutation", "sparse", "discs"), parents, (moving, moving, touching)):
        if count == 0:
            continue
        found = feasible_samples(scene, space, count, seed, (kind,), accept, max_draws, deadline=5.0)
        if progress:
            progress(f"{len(found)} {kind} parents")
        for sample, _ in found:
            children = [c for c in mutants(space, sample.design, seed + sample.index, 10)
                        if moving(analyze(scene, c, deadline=30.0))][:mutants_per_parent]
            designs.append(sample.design)
            labels.append(sample.label)
            parent = len(designs) - 1
            for j, child in enumerate(children):
                designs.append(child)
                labels.append(f"{sample.label}.m{j}")
                pairs.append((parent, len(designs) - 1))
    return designs, labels, pairs


# -- the settings --------------------------------------------------------------------


def sweep_settings(scene, quick=False):
    """The settings of the study around ``scene``'s own fidelity.

    One-factor sweeps: points per sub-triangle with and without the gradient
    correction, load steps, Newton tolerance, contact tolerance and penalty,
    smoothing passes; then a grid of the three cheapest-to-trade keys
    (quadrature, load steps, Newton tolerance) for the Pareto front. ``quick``
    keeps a handful (tests).
    """
    f = scene.fidelity
    if quick:
        return [
            Setting("quadrature", "q1", {"fidelity": {"quadrature": 1}}),
            Setting("quadrature", f"q{f.quadrature}", {}),
            Setting("load_steps", "n5", {"fidelity": {"load_steps": 5}}),
        ]
    out = []
    for q in (1, 3, 6, 7, 12, 25):
        for corrected in (True, False):
            out.append(Setting("quadrature", f"q{q}{'' if corrected else ' plain'}",
                               {"fidelity": {"quadrature": q, "gradient_correction": corrected}}))
    for n in (5, 10, 20, 40, 80):
        out.append(Setting("load_steps", f"n{n}", {"fidelity": {"load_steps": n, "turn_tol": 0.0}}))
    for q, corrected, n in TURN_BASES:
        for turn in TURN_TOLS:
            out.append(Setting("turn", f"q{q}{'' if corrected else ' plain'} n{n} turn {turn:g}", {
                "fidelity": {"quadrature": q, "gradient_correction": corrected, "load_steps": n,
                             "residual_tol": 1e-6, "turn_tol": turn}}))
    for tol in (1e-4, 1e-6, 1e-8, 1e-9, 1e-10, 1e-12):
        out.append(Setting("newton", f"tol {tol:g}", {"fidelity": {"residual_tol": tol}}))
    for tol in (1e-2, 3e-3, 1e-3, 1e-4):
        out.append(Setting("contact", f"pen.tol {tol:g}", {"contact": {"penetration_tol": tol}}))
    for penalty in (1.0, 10.0, 100.0):
        out.append(Setting("contact", f"penalty {penalty:g}", {"contact": {"penalty": penalty}}))
    for passes in (0, 2, 5, 10, 20):
        out.append(Setting("smoothing", f"passes {passes}", {"smoothing": {"passes": passes}}))
    for q, corrected in ((1, True), (3, True), (6, True), (12, True), (25, False)):
        for n in (5, 10, 20, 40):
            for tol in (1e-6, 1e-9):
                out.append(Setting("grid", f"q{q}{'' if corrected else ' plain'} n{n} tol {tol:g}", {
                    "fidelity": {"quadrature": q, "gradient_correction": corrected, "load_steps": n,
                                 "residual_tol": tol, "turn_tol": 0.0}}))
    return out


def mesh_settings(scene, levels=(1, 2, 3)):
    """The same physical region with ``k`` times finer cells, for k in ``levels``.

    ``remove_unaffected_cells`` is off (with it the members are 1-2 cells wide at
    every resolution, so refining would change the topology, not resolve it) and
    the number of passes stays the scene's: the smoothed band narrows with the
    cells, so the geometry tends to the masks' own circles as k grows (passes
    growing with k smooth more and more of the body and leave degenerate cells).
    """
    out = []
    for k in levels:
        out.append(Setting("mesh", f"{k}x cells", {
            "cells_x": scene.cells_x * k, "cells_y": scene.cells_y * k, "cell_radius": scene.cell_radius / k,
            "smoothing": {"remove_unaffected_cells": False}}))
    return out


# -- running -------------------------------------------------------------------------


def run_setting(scene, setting, designs, deadline=STUDY_DEADLINE):
    """Analyse every design at ``setting``; returns a :class:`Run`."""
    from solver import analyze

    local = setting.scene(scene)
    outcomes = []
    for design in designs:
        cpu = time.process_time()
        result = analyze(local, design, deadline=deadline)
        cpu = time.process_time() - cpu
        outcomes.append({
            "status": result.status.value,
            "path": np.array(result.path),
            "load_factors": np.array(result.load_factors),
            "volume_fraction": float(result.volume_fraction),
            "seconds": float(result.timings.get("total", math.nan)),
            "cpu_s": float(cpu),
            "newton_iterations": int(result.newton_iterations),
            "touched": any(bool(np.any(lvl.active)) for lvl in result.contact),
            "onset": result.contact_onset,
        })
    return Run(setting, outcomes)



# -- metrics -------------------------------------------------------------------------


def _length(path):
    path = np.asarray(path, dtype=float).reshape(-1, 2)
    return float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))


def level_error(path, factors, ref_path, ref_factors):
    """Largest distance between two displacement paths at the same load factors, over
    the reference length (-). Both paths are taken relative to their first point.

    Blind between load levels: two paths that agree at every level of ``factors``
    but differ in between have no level error (:func:`curve_distance` sees them).

    Parameters
    ----------
    path, ref_path : ndarray, shape (n+1, 2), (m+1, 2)
        Output-port positions (mm).
    factors, ref_factors : ndarray, shape (n+1,), (m+1,)
        Their load factors; the reference is interpolated linearly at ``factors``.
    """
    u = np.asarray(path, dtype=float) - path[0]  # (n+1, 2)
    v = np.asarray(ref_path, dtype=float) - ref_path[0]  # (m+1, 2)
    at = np.column_stack([np.interp(factors, ref_factors, v[:, k]) for k in range(2)])
    return float(np.max(np.linalg.norm(u - at, axis=1)) / max(_length(v), MIN_PATH_LENGTH))


def curve_distance(path, ref_path, samples=CURVE_SAMPLES):
    """Hausdorff and mean distance between two traced curves, over the reference length.

    Each path is the polyline through its converged levels, taken relative to its
    first point (the undeformed port). Each is sampled at its vertices plus
    ``samples`` points equally spaced in arc length, and the exact distance from
    every sample to the other polyline is taken; the Hausdorff distance is the
    largest of both directions, the mean distance the mean of the two directed
    arc-length means.

    Parameters
    ----------
    path, ref_path : ndarray, shape (n+1, 2), (m+1, 2)
        Output-port positions (mm).
    samples : int

    Returns
    -------
    hausdorff, mean : float
        Over the reference path's length (-).
    """
    from campaign.search.objective import clean_path

    a = clean_path(np.asarray(path, dtype=float).reshape(-1, 2) - path[0])
    b = clean_path(np.asarray(ref_path, dtype=float).reshape(-1, 2) - ref_path[0])
    scale = max(_length(b), MIN_PATH_LENGTH)
    to_b, arc_a = _to_curve(a, b, samples)
    to_a, arc_b = _to_curve(b, a, samples)
    hausdorff = max(float(to_b.max()), float(to_a.max()))
    mean = 0.5 * (_arc_mean(arc_a, to_b) + _arc_mean(arc_b, to_a))
    return hausdorff / scale, mean / scale


def _to_curve(a, b, samples):
    """Distances from samples of polyline ``a`` to polyline ``b`` and the samples' arc lengths."""
    from campaign.search.path_error import point_polyline_distance

    if len(a) < 2:
        return point_polyline_distance(a, b), np.zeros(len(a))
    seg = np.linalg.norm(np.diff(a, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.union1d(arc, np.linspace(0.0, arc[-1], samples))  # vertices and equal spacing, sorted
    points = np.column_stack([np.interp(s, arc, a[:, 0]), np.interp(s, arc, a[:, 1])])
    return point_polyline_distance(points, b), s


def _arc_mean(arc, values):
    """Trapezoidal mean of ``values`` over the arc lengths ``arc`` (plain mean if no length)."""
    if len(arc) < 2 or arc[-1] <= 0.0:
        return float(np.mean(values))
    return float(np.sum(0.5 * (values[1:] + values[:-1]) * np.diff(arc)) / arc[-1])


def objectives(run, targets, weights=None):
    """Objective of every design against every target: array (designs, targets); inf
    where the analysis failed (the climber rejects it)."""
    return scores(run, targets, weights)["total"]


#: Objective terms whose error the study reports one by one ("shape" is shape_a + shape_b).
TERMS = ("shape_a", "shape_b", "shape", "length", "orientation")


def scores(run, targets, weights=None):
    """Objective, its terms and the designer's path error of every design and target.

    Returns
    -------
    dict of ndarray, shape (designs, targets)
        ``total`` (inf where the analysis failed), every name of :data:`TERMS` and
        ``designer`` (Hausdorff distance to the target over the target length),
        NaN where the analysis failed.
    """
    from campaign.search.objective import score_result
    from campaign.search.path_error import path_error as designer_path_error

    shape = (len(run.outcomes), len(targets))
    out = {"total": np.full(shape, np.inf), **{k: np.full(shape, np.nan) for k in (*TERMS, "designer")}}
    for i, o in enumerate(run.outcomes):
        record = _Scored(o)
        for j, target in enumerate(targets):
            status, value, terms = score_result(record, target, weights)
            if status != "converged":
                continue
            out["total"][i, j] = value
            values = terms.as_dict()
            values["shape"] = terms.shape_a + terms.shape_b
            for key in TERMS:
                out[key][i, j] = values[key]
            out["designer"][i, j] = designer_path_error(o["path"], target).hausdorff_rel
    return out


@dataclass
class _Scored:
    """What :func:`score_result` reads, from an outcome dict."""

    outcome: dict

    @property
    def status(self):
        return self.outcome["status"]

    @property
    def path(self):
        return self.outcome["path"]

    @property
    def load_factors(self):
        return self.outcome["load_factors"]

    @property
    def volume_fraction(self):
        return self.outcome["volume_fraction"]


def kendall_tau(values, reference):
    """Kendall tau-b of two score vectors; failures (inf) rank last, together."""
    from scipy.stats import kendalltau

    a, b = _ranked(values), _ranked(reference)
    if len(a) < 2:
        return math.nan
    tau = kendalltau(a, b).statistic
    return float(tau) if math.isfinite(tau) else (1.0 if np.array_equal(a, b) else 0.0)


def _ranked(values):
    v = np.asarray(values, dtype=float)
    finite = np.isfinite(v)
    worst = (np.max(np.abs(v[finite])) + 1.0) * 10.0 if finite.any() else 1.0
    return np.where(finite, v, worst)


def pair_agreement(values, reference, pairs):
    """Share of (parent, mutant) pairs ordered as in the reference (NaN without pairs).

    Pairs the reference cannot order (equal or both failed) are left out."""
    ref, got = _ranked(reference), _ranked(values)
    agree = total = 0
    for p, c in pairs:
        want = np.sign(ref[c] - ref[p])
        if want == 0:
            continue
        total += 1
        agree += int(np.sign(got[c] - got[p]) == want)
    return agree / total if total else math.nan


def summarise(run, reference, targets, pairs, contact_designs=(), weights=None, base=None):
    """One row of the study table: cost and error of ``run`` against ``reference``.

    Times are CPU seconds of the analysing process (less disturbed than wall time
    by other jobs on a shared machine; the solver is single-threaded), wall time is
    kept as ``wall_median_s``. ``base``, a Run of the scene's own fidelity, adds
    ``path_error_vs_base_p90``: the setting's own effect, apart from the others.
    """
    errors = _path_errors(run, reference)
    failures = Counter(o["status"] for o, r in zip(run.outcomes, reference.outcomes)
                       if r["status"] == "converged" and o["status"] != "converged")
    got, want = scores(run, targets, weights), scores(reference, targets, weights)
    f, f_ref = got["total"], want["total"]
    both = np.isfinite(f) & np.isfinite(f_ref)
    rel = np.abs(f[both] - f_ref[both]) / np.maximum(np.abs(f_ref[both]), 1e-12)
    taus = [kendall_tau(f[:, j], f_ref[:, j]) for j in range(f.shape[1])]
    agreements = [pair_agreement(f[:, j], f_ref[:, j], pairs) for j in range(f.shape[1])]
    cpu = np.array([o.get("cpu_s", o["seconds"]) for o in run.outcomes])
    contact_err = errors["curve"][list(contact_designs)] if len(contact_designs) else np.array([math.nan])
    vs_base = _path_errors(run, base)["curve"] if base is not None else np.array([math.nan])
    row = {
        "group": run.setting.group,
        "label": run.setting.label,
        "changes": run.setting.changes,
        "designs": len(run.outcomes),
        "compared": int(np.count_nonzero(np.isfinite(errors["curve"]))),
        "failures": int(sum(failures.values())),
        "failure_statuses": dict(failures),
        "median_s": float(np.median(cpu)),
        "p90_s": float(np.percentile(cpu, 90)),
        "wall_median_s": float(np.median([o["seconds"] for o in run.outcomes])),
        "newton_iterations": float(np.median([o["newton_iterations"] for o in run.outcomes])),
        "levels": float(np.median([len(o["load_factors"]) for o in run.outcomes])),
        **_spread("path_error", errors["curve"]),
        **_spread("path_mean_error", errors["mean"]),
        **_spread("level_error", errors["level"]),
        "contact_path_error_max": _stat(np.nanmax, contact_err),
        "path_error_vs_base_p90": _stat(lambda e: np.nanpercentile(e, 90), vs_base),
        "objective_error_median": float(np.median(rel)) if len(rel) else None,
        "objective_error_p90": float(np.percentile(rel, 90)) if len(rel) else None,
        "kendall_tau": _stat(np.nanmean, np.array(taus)),
        "kendall_tau_min": _stat(np.nanmin, np.array(taus)),
        "pair_agreement": _stat(np.nanmean, np.array(agreements)),
    }
    for key in TERMS:
        row.update(_spread(f"{key}_error", term_errors(got[key], want[key])))
    row.update(_spread("designer_error", np.abs(got["designer"] - want["designer"])))
    return row


def term_errors(values, reference):
    """|t - t_ref| / |t_ref| of one objective term, per design and target (flattened; NaN
    where either failed); terms below :data:`MIN_TERM` are compared in absolute terms."""
    values, reference = np.ravel(values), np.ravel(reference)
    return np.abs(values - reference) / np.maximum(np.abs(reference), MIN_TERM)


def _spread(name, values):
    """``{name}_median``, ``_p90`` and ``_max`` of ``values`` (NaN ignored; None if none)."""
    return {f"{name}_median": _stat(np.nanmedian, values),
            f"{name}_p90": _stat(lambda e: np.nanpercentile(e, 90), values),
            f"{name}_max": _stat(np.nanmax, values)}


def _path_errors(run, reference):
    """Per design: curve (Hausdorff), mean and level error (NaN where either analysis failed)."""
    out = {"curve": [], "mean": [], "level": []}
    for o, r in zip(run.outcomes, reference.outcomes):
        if o["status"] == "converged" and r["status"] == "converged":
            hausdorff, mean = curve_distance(o["path"], r["path"])
            level = level_error(o["path"], o["load_factors"], r["path"], r["load_factors"])
        else:
            hausdorff = mean = level = math.nan
        out["curve"].append(hausdorff)
        out["mean"].append(mean)
        out["level"].append(level)
    return {k: np.array(v) for k, v in out.items()}


def _stat(fn, values):
    values = np.asarray(values, dtype=float)
    if not np.any(np.isfinite(values)):
        return None
    return float(fn(values))


# -- front and presets ---------------------------------------------------------------


def pareto_front(rows):
    """Rows of numerical settings with no failure that no other such row beats in
    both median time and p90 path error, fastest first."""
    pool = [r for r in rows if r["group"] not in EXCLUDED_GROUPS and r["failures"] == 0
            and r["path_error_p90"] is not None]
    front = []
    for r in sorted(pool, key=lambda r: (r["median_s"], r["path_error_p90"])):
        if not front or r["path_error_p90"] < front[-1]["path_error_p90"]:
            front.append(r)
    return front


def preset_candidates(rows, rules=None, resolution=TIME_RESOLUTION, base=None):
    """{name: rows meeting the rule, in order of preference} (see :func:`choose_presets`);
    ``base``: the study's scene fidelity (the rows' changes apply to it)."""
    rules = PRESET_RULES if rules is None else rules
    # A preset is a fidelity section: a row that also changes contact settings cannot be one.
    pool = [r for r in rows if r["group"] not in EXCLUDED_GROUPS and r["failures"] == 0
            and set(r["changes"]) <= {"fidelity"}]
    out = {}
    for name, rule in rules.items():
        fits = [r for r in pool if all(r[k] is not None and (r[k] <= v if "error" in k else r[k] >= v)
                                       for k, v in rule.items())]
        if not fits:
            out[name] = []
            continue
        fastest = min(r["median_s"] for r in fits)
        # Most accurate first (p90, then median path error); where the measurement cannot
        # tell settings apart, the preset's current fidelity stays (a default moves only for
        # a measured gain, not for timing noise); then the faster.
        quick = sorted((r for r in fits if r["median_s"] <= (1.0 + resolution) * fastest),
                       key=lambda r: (r["path_error_p90"], r.get("path_error_median") or 0.0,
                                      not _is_preset(r, name, base), r["median_s"]))
        rest = sorted((r for r in fits if r not in quick), key=lambda r: r["median_s"])
        out[name] = quick + rest
    return out


def _is_preset(row, name, base):
    """Whether ``row`` stands for preset ``name``'s current fidelity (``base``: the
    study's scene fidelity, which the row's changes are applied to)."""
    current = PRESETS.get(name)
    values = {**FIDELITY_KEYS_SINCE, **(base or {}), **row["changes"].get("fidelity", {})}
    return current is not None and all(values.get(k) == v for k, v in current.items())


def choose_presets(rows, rules=None, resolution=TIME_RESOLUTION, base=None):
    """{name: row}: per rule, of the failure-free numerical rows that meet it and take
    at most (1 + resolution) times the fastest such row's median time, the one with
    the smallest p90 (then median) path error; on a tie the preset's current fidelity
    (None when no row meets the rule)."""
    return {name: (c[0] if c else None)
            for name, c in preset_candidates(rows, rules, resolution, base).items()}


def robustness_designs(scene, space, draws, seed=7):
    """The designs among the first ``draws`` of the stress sweep's families that pass
    the checks before any FE work (the ones a preset can fail on)."""
    from solver import analyze

    from campaign.studies.random_designs import samples

    out = []
    for i in range(draws):
        sample = samples(space, 1, seed, start=i, anchor=scene.input_point)[0]
        if analyze(scene, sample.design, deadline=1e-3).status.value != "infeasible":
            out.append(sample)
    return out


def robust_presets(report, scene, samples, progress=None):
    """Re-choose the presets so that each also converges on every one of ``samples``:
    the candidates of :func:`preset_candidates` are tried in order of preference, each
    until its first failure (which rules it out).
    Records what was tried in ``report["robustness"]`` and updates ``report["presets"]``."""
    say = progress or (lambda message: None)
    tried = {}
    candidates = preset_candidates(report["rows"], report.get("rules"), base=report.get("base_fidelity"))
    for name, rows in candidates.items():
        tried[name] = []
        seen = []
        for row in rows:
            fidelity = preset_fidelity(report, row)
            if fidelity in seen:  # the same settings under another label
                continue
            seen.append(fidelity)
            local = scene.with_changes(fidelity=fidelity)
            failed, checked, why = _first_failure(local, samples)
            tried[name].append({"label": row_key(row), "failures": failed, "checked": checked, "why": why})
            say(f"robustness {name}: {row_key(row)}: "
                + (f"fails on {failed[0]} ({checked} of {len(samples)} analysed; {why})" if failed
                   else f"converges on all {len(samples)}"))
            if not failed:
                report["presets"][name] = _preset_entry(report, row)
                break
        else:
            report["presets"][name] = None
    report["robustness"] = {"designs": len(samples), "tried": tried}
    return report


def _first_failure(scene, samples):
    """([label of the first sample that does not converge] or [], samples analysed,
    its status and reason).

    A candidate is ruled out by one failure, so the stage stops there: the failing
    candidates, most of the list, cost a few analyses instead of all of them."""
    from solver import analyze

    for k, sample in enumerate(samples):
        # The study's deadline, not the scene's: a loaded machine must not fail a setting.
        result = analyze(scene, sample.design, deadline=STUDY_DEADLINE)
        if not result.ok:
            return [sample.label], k + 1, f"{result.status.value}: {result.reason}"[:200]
    return [], len(samples), ""


def preset_fidelity(report, row):
    """The full fidelity section a chosen row stands for (the scene's + its changes)."""
    values = {**FIDELITY_KEYS_SINCE, **report["base_fidelity"]}
    values.update(row["changes"].get("fidelity", {}))
    return values


#: Fidelity keys added after a report may have been saved, with the value that every analysis
#: of that time had (``subcell`` 0: one element per cell).
FIDELITY_KEYS_SINCE = {"subcell": 0}


# -- the whole study -----------------------------------------------------------------


def run_study(scene, space, targets, seed=2016, quick=False, mesh_levels=(1, 2, 3), progress=None,
              parents=(4, 4, 4), groups=None):
    """Run the study; returns the JSON-ready report (see ``docs/accuracy.md``).

    ``groups``, a collection of setting groups (``quadrature``, ``load_steps``,
    ``turn``, ``newton``, ``contact``, ``smoothing``, ``grid``), restricts the sweep
    to them (a reduced study); None runs all.
    """
    say = progress or (lambda message: None)
    t0 = time.perf_counter()
    designs, labels, pairs = study_designs(scene, space, seed, parents, progress=say)
    say(f"{len(designs)} designs, {len(pairs)} parent-mutant pairs ({time.perf_counter() - t0:.0f} s)")
    reference_setting = Setting("reference", "reference", REFERENCE)
    reference = run_setting(scene, reference_setting, designs)
    keep = [i for i, o in enumerate(reference.outcomes) if o["status"] == "converged"]
    if len(keep) < len(designs):
        say(f"{len(designs) - len(keep)} design(s) fail at the reference and are left out")
        designs, labels, pairs, reference = _subset(designs, labels, pairs, reference, keep)
    contact = [i for i, o in enumerate(reference.outcomes) if o["touched"]]
    base = run_setting(scene, Setting("default", "scene default"), designs)
    rows = [summarise(reference, reference, targets, pairs, contact, base=base)]
    settings = [s for s in sweep_settings(scene, quick) if groups is None or s.group in groups]
    done = [(scene, base)]  # (scene, Run): a setting that yields an equal scene reuses the measurement
    default_key = None  # the first row that is the scene's own fidelity
    for k, setting in enumerate(settings):
        local = setting.scene(scene)
        previous = next((run for other, run in done if other == local), None)
        if previous is None:
            run = run_setting(scene, setting, designs)
            done.append((local, run))
        else:
            run = Run(setting, previous.outcomes)
        rows.append(summarise(run, reference, targets, pairs, contact, base=base))
        if local == scene and default_key is None:
            default_key = row_key(rows[-1])
        say(f"[{k + 1}/{len(settings)}] {setting.group} {setting.label}: median {rows[-1]['median_s']:.3f} s, "
            f"p90 path error {_fmt(rows[-1]['path_error_p90'])}" + ("" if previous is None else " (same scene)"))
    mesh_rows = []
    if mesh_levels:
        mesh_runs = [run_setting(scene, s, designs) for s in mesh_settings(scene, mesh_levels)]
        finest = mesh_runs[-1]
        for run in mesh_runs:
            mesh_rows.append(summarise(run, finest, targets, pairs, contact))
            say(f"mesh {run.setting.label}: median {mesh_rows[-1]['median_s']:.3f} s, "
                f"p90 path error {_fmt(mesh_rows[-1]['path_error_p90'])}")
    return finish_report({
        "scene": scene.name,
        "seed": seed,
        "designs": labels,
        "pairs": pairs,
        "contact_designs": [labels[i] for i in contact],
        "targets": [getattr(t, "name", "") for t in targets],
        "reference": REFERENCE,
        "rows": rows,
        "mesh": mesh_rows,
        "base_fidelity": asdict(scene.fidelity),
        "default": default_key,
        "groups": None if groups is None else sorted(groups),
        "seconds": time.perf_counter() - t0,
    })


def finish_report(report):
    """Add (or redo, after a change of the rules) the Pareto front and the presets."""
    rows = report["rows"]
    report["front"] = [row_key(r) for r in pareto_front(rows)]
    report["rules"] = PRESET_RULES
    report["presets"] = {name: None if row is None else _preset_entry(report, row)
                         for name, row in choose_presets(rows, base=report.get("base_fidelity")).items()}
    tried = (report.get("robustness") or {}).get("tried", {})
    by_key = {row_key(r): r for r in rows}
    for name, candidates in preset_candidates(rows, base=report.get("base_fidelity")).items():
        # A saved robustness stage rules out the candidates that failed it, and every
        # row of the same fidelity (the stage tries each fidelity once).
        failed = [preset_fidelity(report, by_key[t["label"]]) for t in tried.get(name, [])
                  if t["failures"] and t["label"] in by_key]
        row = next((r for r in candidates if preset_fidelity(report, r) not in failed), None)
        report["presets"][name] = None if row is None else _preset_entry(report, row)
    return report


def _preset_entry(report, row):
    return {"label": row_key(row), "fidelity": preset_fidelity(report, row), **{k: row[k] for k in _PRESET_KEYS}}


_RULE_NAMES = {"path_error_p90": "p90 path (curve) error", "objective_error_median": "median objective error",
               "shape_error_p90": "p90 shape-term error", "kendall_tau": "Kendall tau",
               "pair_agreement": "pair agreement"}
_PRESET_KEYS = ("median_s", "p90_s", "path_error_median", "path_error_p90", "objective_error_median",
                "shape_error_p90", "shape_error_max", "designer_error_p90", "kendall_tau", "pair_agreement")


def _subset(designs, labels, pairs, reference, keep):
    index = {old: new for new, old in enumerate(keep)}
    pairs = [(index[p], index[c]) for p, c in pairs if p in index and c in index]
    reference = Run(reference.setting, [reference.outcomes[i] for i in keep])
    return [designs[i] for i in keep], [labels[i] for i in keep], pairs, reference


def _flat(changes, prefix=""):
    out = {}
    for key, value in changes.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _fmt(value, digits=1):
    return "-" if value is None else f"{value:.{digits}e}"


# -- output ----------------------------------------------------------------------------

def row_key(row):
    """Unique name of a study row, ``"group: label"``."""
    return f"{row['group']}: {row['label']}"


def _failures(r):
    statuses = r.get("failure_statuses")
    detail = "" if not statuses else " (" + ", ".join(f"{v} {k}" for k, v in statuses.items()) + ")"
    return str(r["failures"]) + detail


_COLUMNS = (
    ("setting", row_key),
    ("median s", lambda r: f"{r['median_s']:.3f}"),
    ("p90 s", lambda r: f"{r['p90_s']:.3f}"),
    ("Newton it", lambda r: f"{r['newton_iterations']:.0f}"),
    ("levels", lambda r: "-" if r.get("levels") is None else f"{r['levels']:.0f}"),
    ("fail", _failures),
    ("n", lambda r: str(r.get("compared", ""))),
    ("path err med", lambda r: _fmt(r["path_error_median"])),
    ("path err p90", lambda r: _fmt(r["path_error_p90"])),
    ("path err max", lambda r: _fmt(r["path_error_max"])),
    ("contact max", lambda r: _fmt(r["contact_path_error_max"])),
    ("vs default p90", lambda r: _fmt(r.get("path_error_vs_base_p90"))),
    ("level err p90", lambda r: _fmt(r.get("level_error_p90"))),
    ("obj err med", lambda r: _fmt(r["objective_error_median"])),
    ("tau", lambda r: "-" if r["kendall_tau"] is None else f"{r['kendall_tau']:.3f}"),
    ("pairs", lambda r: "-" if r["pair_agreement"] is None else f"{r['pair_agreement']:.3f}"),
)

#: The per-term table: relative error of each objective term (median / p90 over the
#: design-target pairs), the shape sum's maximum, and the designer's path error.
_TERM_COLUMNS = (
    ("setting", row_key),
    ("shape a med / p90", lambda r: _pair(r, "shape_a_error")),
    ("shape b med / p90", lambda r: _pair(r, "shape_b_error")),
    ("shape a+b med / p90", lambda r: _pair(r, "shape_error")),
    ("shape a+b max", lambda r: _fmt(r.get("shape_error_max"))),
    ("length med / p90", lambda r: _pair(r, "length_error")),
    ("orientation med / p90", lambda r: _pair(r, "orientation_error")),
    ("designer err med / p90 / max", lambda r: _pair(r, "designer_error") + " / " + _fmt(r.get("designer_error_max"))),
    ("path mean err p90", lambda r: _fmt(r.get("path_mean_error_p90"))),
)


def _pair(row, name):
    return f"{_fmt(row.get(name + '_median'))} / {_fmt(row.get(name + '_p90'))}"


def markdown_table(rows, front=(), columns=_COLUMNS):
    """Rows as a Markdown table; rows on the Pareto front are marked with a star."""
    lines = ["| " + " | ".join(name for name, _ in columns) + " |",
             "|---|" + "---:|" * (len(columns) - 1)]
    for r in rows:
        cells = [fn(r) for _, fn in columns]
        if row_key(r) in front:
            cells[0] = f"**{cells[0]}** *"
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def term_table(rows, front=()):
    """Per-term objective errors and the designer's path error of every row, as Markdown."""
    return markdown_table(rows, front, _TERM_COLUMNS)


def preset_table(report):
    """The chosen presets as a Markdown table."""
    lines = ["| preset | fidelity | median s | p90 s | path err med | path err p90 | shape err p90 | "
             "shape err max | designer err p90 | obj err med | tau | pairs |",
             "|---|---|" + "---:|" * 10]
    for name, p in report["presets"].items():
        if p is None:
            lines.append(f"| `{name}` | no setting meets the rule |" + " |" * 10)
            continue
        lines.append(f"| `{name}` | {fidelity_text(p['fidelity'])} | {p['median_s']:.3f} | {p['p90_s']:.3f} | "
                     f"{_fmt(p['path_error_median'])} | {_fmt(p['path_error_p90'])} | "
                     f"{_fmt(p.get('shape_error_p90'))} | {_fmt(p.get('shape_error_max'))} | "
                     f"{_fmt(p.get('designer_error_p90'))} | "
                     f"{_fmt(p['objective_error_median'])} | {p['kendall_tau']:.3f} | {p['pair_agreement']:.3f} |")
    return "\n".join(lines)


def fidelity_text(fid):
    """A fidelity section in a few words, e.g. ``12 pt, 5 steps, tol 1e-06``."""
    turn = fid.get("turn_tol", 0.0)
    return (f"{fid['quadrature']} pt{'' if fid['gradient_correction'] else ' plain'}, "
            f"{fid['load_steps']} steps, tol {fid['residual_tol']:g}" + (f", turn {turn:g} deg" if turn else ""))


def _robustness_lines(report):
    rob = report.get("robustness")
    if not rob:
        return []
    lines = [f"and that converges on all {rob['designs']} designs of the stress sweep's first draws that reach "
             "the FE stage (candidates tried in order):", ""]
    for name, tried in rob["tried"].items():
        text = "; ".join(_tried_text(t, rob["designs"]) for t in tried)
        lines.append(f"* `{name}`: {text or 'no candidate'}")
    return lines + [""]


def _tried_text(t, designs):
    if not t["failures"]:
        return f"{t['label']}: converges on all"
    if "checked" in t:  # the stage stopped at the first failure
        return f"{t['label']}: fails on {t['failures'][0]} ({t['checked']} of {designs} analysed)"
    return f"{t['label']}: {len(t['failures'])} failed ({', '.join(t['failures'][:3])})"


def markdown_report(report, figures=(), command=""):
    """Everything the study measured, as Markdown (the generated part of docs/accuracy.md)."""
    n = len(report["designs"])
    parts = []
    if command:
        parts += [f"`{command}` ({report['seconds'] / 60:.0f} min on this machine)", ""]
    parts += [
        f"{n} designs of `{report['scene']}` (seed {report['seed']}), {len(report['pairs'])} parent-mutant pairs, "
        f"{len(report['contact_designs'])} with active contact at the reference; objectives against "
        f"{len(report['targets'])} targets ({', '.join(report['targets'])}).",
        "",
        "Reference: " + ", ".join(f"`{k}: {v}`" for k, v in _flat(report["reference"]).items()) + ".",
        "",
        "### Presets",
        "",
        "Each preset is, of the failure-free numerical settings that meet its rule, the most accurate one "
        f"within {TIME_RESOLUTION:.0%} of the fastest (median CPU time per analysis; times repeat to about "
        "that on this shared machine):",
        "",
        *[f"* `{name}`: " + ", ".join(f"{_RULE_NAMES[k]} {'<=' if 'error' in k else '>='} {v:g}"
                                       for k, v in rule.items())
          for name, rule in report.get("rules", PRESET_RULES).items()],
        "",
        *_robustness_lines(report),
        preset_table(report),
        "",
        "### All settings",
        "",
        "Starred rows are on the Pareto front (failure-free numerical settings no other setting "
        "beats in both median time and p90 path error).",
        "",
        markdown_table(report["rows"], report["front"]),
        "",
        "Objective terms: relative error |t - t_ref| / |t_ref| of each term over the design-target "
        "pairs (median / p90; the shape sum's maximum too), and the change of the designer's path error "
        "(Hausdorff distance to the target over the target length, absolute); \"path mean err\" is the "
        "mean curve distance over the reference length.",
        "",
        term_table(report["rows"], report["front"]),
    ]
    if report["mesh"]:
        parts += ["", "### Mesh resolution", "",
                  "Against the finest mesh (its own row is the reference), at the scene's fidelity, with "
                  "`remove_unaffected_cells` off and the scene's smoothing passes.", "",
                  markdown_table(report["mesh"])]
    for path in figures:
        parts += ["", f"![{os.path.splitext(os.path.basename(path))[0]}]({path})"]
    return "\n".join(parts)


def save_figures(report, directory):
    """Draw the Pareto front (p90 path error and pair agreement against median time);
    returns the PNG paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(directory, exist_ok=True)
    rows = [r for r in report["rows"] if r["group"] not in EXCLUDED_GROUPS and r["path_error_p90"] is not None]
    front = sorted((r for r in rows if row_key(r) in report["front"]), key=lambda r: r["median_s"])
    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    for group in sorted({r["group"] for r in rows}):
        sel = [r for r in rows if r["group"] == group]
        ax.scatter([r["median_s"] for r in sel], [max(r["path_error_p90"], 1e-9) for r in sel], s=18,
                   label=group, alpha=0.8)
    failed = [r for r in rows if r["failures"]]
    if failed:
        ax.scatter([r["median_s"] for r in failed], [max(r["path_error_p90"], 1e-9) for r in failed], s=60,
                   facecolors="none", edgecolors="red", label="with failures")
    ax.step([r["median_s"] for r in front], [max(r["path_error_p90"], 1e-9) for r in front], where="post",
            color="black", lw=1.0, label="Pareto front")
    default = next((r for r in rows if row_key(r) == report.get("default")), None)
    if default is not None:
        ax.scatter([default["median_s"]], [max(default["path_error_p90"], 1e-9)], marker="s", s=70,
                   facecolors="none", edgecolors="black", label="scene default")
    for name, p in report["presets"].items():
        if p is not None:
            ax.annotate(name, (p["median_s"], max(p["path_error_p90"], 1e-9)), textcoords="offset points",
                        xytext=(6, 6), fontsize=9, weight="bold")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("median CPU time per analysis (s)")
    ax.set_ylabel("p90 path error / path length")
    ax.set_title(f"{report['scene']}: accuracy against cost ({len(report['designs'])} designs)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = os.path.join(directory, "accuracy_pareto.png")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [path]


#: Markers delimiting a generated block of a docs page.
_BEGIN, _END = "<!-- BEGIN generated:{key} -->", "<!-- END generated:{key} -->"


def write_doc_section(path, key, body):
    """Replace the generated block ``key`` of the Markdown file ``path`` by ``body``.

    The block lies between ``<!-- BEGIN generated:key -->`` and
    ``<!-- END generated:key -->``; it is appended when the file has none, and the
    file is created when missing. The text around the block is left alone.
    """
    begin, end = _BEGIN.format(key=key), _END.format(key=key)
    block = f"{begin}\n{body.rstrip()}\n{end}"
    text = ""
    if os.path.exists(path):
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        tail = rest.split(end, 1)[1]
        text = head + block + tail
    else:
        text = (text.rstrip() + "\n\n" if text.strip() else "") + block + "\n"
    tmp = f"{path}.tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(tmp, path)
