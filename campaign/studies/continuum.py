"""Accuracy against the continuum: every fidelity measured against a mesh-converged reference.

The study of :mod:`campaign.studies.accuracy` measures settings against the finest setting
of the same element (one mean-value-coordinate polygon per honeycomb cell), so it cannot
see the error of that element. Here the reference is the continuum itself:

* **Ladder.** Every design is analysed with quadratic triangles at ``fidelity.subcell``
  1, 2 and 3 (:mod:`solver.geometry.subcell`; each level halves the element size), all at
  the same fine load stepping (:data:`LADDER_STEPPING`), so that the differences between
  the rungs are the discretisation's.
* **Richardson extrapolation.** The three traced paths are sampled at the same load
  factors; the observed order p = log2(|d2 - d1| / |d3 - d2|) of the port displacement d at
  full load (clipped to [:data:`MIN_ORDER`, :data:`MAX_ORDER`]) extrapolates every sample,
  u = u3 + (u3 - u2) / (2**p - 1), and the load at which contact first starts alike. The
  reference's own uncertainty, |u - u3| / |u|, is reported with it.
* **Rows.** Each setting of :func:`continuum_settings` is scored against that reference
  with the accuracy study's metrics (curve distance of the traced paths, objective and
  its terms against every target, the designer's path error), plus the port displacement
  at full load (|d - d_ref| / |d_ref|) and the contact onset load (absolute, in load
  factor), and the CPU seconds of an analysis.

Designs are real mechanisms (the best designs of a campaign), each analysed as designed
("contact") and with contact and self-contact off ("no contact").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from campaign.studies.accuracy import Run, Setting, _stat, preset, run_setting, summarise

#: Load stepping of the ladder: fine enough that the rungs differ by their elements only.
LADDER_STEPPING = {"load_steps": 10, "turn_tol": 2.5}
#: Contact onsets of the ladder are located to this fraction of an increment.
LADDER_ONSET_TOL = 0.01
#: Rungs of the ladder (``fidelity.subcell``), coarse to fine, halving the element size.
LADDER = (1, 2, 3)
#: Bounds of the observed order of convergence used to extrapolate.
MIN_ORDER, MAX_ORDER = 1.0, 4.0
#: Load factors at which the ladder's paths are compared and extrapolated.
SAMPLES = 201


def continuum_settings():
    """The settings the study scores: the search presets and the refinement levels."""
    return [
        Setting("continuum", "standard: 1 MVC element a cell", {}),
        Setting("continuum", "paper: 1 MVC element a cell", {"fidelity": preset("paper")}),
        Setting("continuum", "standard + subcell 1", {"fidelity": {"subcell": 1}}),
        Setting("continuum", "standard + subcell 2", {"fidelity": {"subcell": 2}}),
    ]


def ladder_settings():
    """The rungs of the reference ladder."""
    return [Setting("ladder", f"subcell {k}, {LADDER_STEPPING['load_steps']} steps, turn {LADDER_STEPPING['turn_tol']}",
                    {"fidelity": {"subcell": k, **LADDER_STEPPING}, "contact": {"onset_tol": LADDER_ONSET_TOL}})
            for k in LADDER]


def without_contact(scene):
    """``scene`` with disc and self-contact off (the designs' members alone)."""
    return scene.with_changes(effects={"contact": "off", "self_contact": "off"})


@dataclass(frozen=True)
class Extrapolated:
    """The Richardson reference of one design."""

    path: np.ndarray  #: (SAMPLES, 2) port positions (mm)
    load_factors: np.ndarray  #: (SAMPLES,)
    order: float  #: observed order of the port displacement at full load
    uncertainty: float  #: |d_ref - d3| / |d_ref| at full load (-)
    onset: float  #: load factor at which contact first starts (NaN: none)


def richardson(outcomes):
    """Extrapolate one design's three ladder outcomes (coarse to fine); None if one failed."""
    if any(o["status"] != "converged" for o in outcomes):
        return None
    grid = np.linspace(0.0, 1.0, SAMPLES)
    start = outcomes[-1]["path"][0]
    u = [_at(o["path"] - o["path"][0], o["load_factors"], grid) for o in outcomes]
    d1, d2, d3 = (x[-1] for x in u)
    coarse, fine = np.linalg.norm(d2 - d1), np.linalg.norm(d3 - d2)
    order = MAX_ORDER if fine <= 1e-12 * max(coarse, 1e-300) else float(np.clip(np.log2(coarse / fine),
                                                                                 MIN_ORDER, MAX_ORDER))
    gain = 1.0 / (2.0**order - 1.0)
    ext = u[2] + gain * (u[2] - u[1])
    onsets = [o["onset"] for o in outcomes]
    onset = onsets[2] + gain * (onsets[2] - onsets[1]) if all(math.isfinite(v) for v in onsets[1:]) else math.nan
    scale = max(float(np.linalg.norm(ext[-1])), 1e-300)
    return Extrapolated(start + ext, grid, order, float(np.linalg.norm(ext[-1] - d3)) / scale, float(onset))


def _reached(outcome):
    """Load fraction of an outcome's last converged level."""
    factors = np.asarray(outcome["load_factors"], dtype=float)
    return float(factors[-1]) if len(factors) else 0.0


def _at(u, factors, grid):
    """A path (n, 2) given at increasing load ``factors`` interpolated at ``grid``."""
    return np.column_stack([np.interp(grid, factors, u[:, k]) for k in range(2)])


def reference_run(ladder_runs):
    """A :class:`Run` of the extrapolated reference, one outcome per design."""
    outcomes = []
    for per_design in zip(*(run.outcomes for run in ladder_runs)):
        ext = richardson(per_design)
        finest = per_design[-1]
        if ext is None:
            failed = [(k, o) for k, o in zip(LADDER, per_design) if o["status"] != "converged"]
            outcomes.append({**finest, "status": failed[0][1]["status"], "order": math.nan, "uncertainty": math.nan,
                             "failed_rungs": [{"subcell": k, "status": o["status"], "load": _reached(o)}
                                              for k, o in failed]})
            continue
        outcomes.append({**finest, "path": ext.path, "load_factors": ext.load_factors, "onset": ext.onset,
                         "order": ext.order, "uncertainty": ext.uncertainty})
    setting = Setting("reference", f"Richardson from subcell {', '.join(map(str, LADDER))}")
    return Run(setting, outcomes)


def port_errors(run, reference):
    """Per design |d - d_ref| / |d_ref| of the port displacement at full load (NaN: failed)."""
    out = []
    for o, r in zip(run.outcomes, reference.outcomes):
        if o["status"] != "converged" or r["status"] != "converged":
            out.append(math.nan)
            continue
        d, d_ref = o["path"][-1] - o["path"][0], r["path"][-1] - r["path"][0]
        out.append(float(np.linalg.norm(d - d_ref) / max(np.linalg.norm(d_ref), 1e-300)))
    return np.array(out)


def onset_errors(run, reference):
    """Per design |onset - onset_ref| (load factor; NaN where either has none)."""
    return np.array([abs(o.get("onset", math.nan) - r.get("onset", math.nan))
                     if o["status"] == "converged" and r["status"] == "converged" else math.nan
                     for o, r in zip(run.outcomes, reference.outcomes)])


def continuum_row(run, reference, targets, contact_designs):
    """The accuracy study's row of ``run`` plus the port and onset errors."""
    row = summarise(run, reference, targets, pairs=(), contact_designs=contact_designs)
    port, onset = port_errors(run, reference), onset_errors(run, reference)
    row.update({
        "port_error": port.tolist(),
        "port_error_median": _stat(np.nanmedian, port),
        "port_error_max": _stat(np.nanmax, port),
        "onset_error": onset.tolist(),
        "onset_error_max": _stat(np.nanmax, onset),
        "cpu_total_s": float(sum(o["cpu_s"] for o in run.outcomes)),
    })
    return row


def run_continuum_study(scene, designs, labels, targets, deadline=3600.0, progress=None):
    """The whole study; returns a JSON-ready report.

    Parameters
    ----------
    scene : Scene
        As the campaign analysed the designs (e.g. with ``contact.rest_overlap`` drop).
    designs : list of Design
    labels : list of str
        A name per design.
    targets : list of TargetPath
        For the objective's terms.
    """
    say = progress or (lambda message: None)
    cases = [("contact", scene), ("no contact", without_contact(scene))]
    report = {"designs": list(labels), "cases": [], "ladder": {}}
    for case, local in cases:
        ladder = []
        for setting in ladder_settings():
            ladder.append(run_setting(local, setting, designs, deadline))
            say(f"{case}: {setting.label}: {sum(o['cpu_s'] for o in ladder[-1].outcomes):.0f} CPU s")
        reference = reference_run(ladder)
        contact = [i for i, o in enumerate(reference.outcomes) if o.get("touched")]
        rows = []
        for run in [run_setting(local, s, designs, deadline) for s in continuum_settings()] + ladder:
            rows.append(continuum_row(run, reference, targets, contact))
            say(f"{case}: {run.setting.label}: port error max {rows[-1]['port_error_max']}")
        report["cases"].append({
            "case": case,
            "rows": rows,
            "reference": [{"design": label, "status": o["status"], "order": o.get("order"),
                           "uncertainty": o.get("uncertainty"), "onset": o.get("onset"),
                           "failed_rungs": o.get("failed_rungs", []),
                           "port": (o["path"][-1] - o["path"][0]).tolist() if o["status"] == "converged" else None}
                          for label, o in zip(labels, reference.outcomes)],
        })
    return report


def markdown_continuum(report, command=""):
    """The study's tables as Markdown (docs/accuracy.md, "Against the continuum")."""
    lines = []
    if command:
        lines += [f"`{command}`", ""]
    lines += [f"Designs: {', '.join(report['designs'])}.", ""]
    for case in report["cases"]:
        lines += [f"**{case['case']}**: reference per design (observed order p, the reference's own "
                  "uncertainty |d_ref − d_3| / |d_ref|, contact onset load, port displacement at full load):", ""]
        lines += ["| design | status | p | uncertainty | onset | port displacement (mm) |", "|---|---|---:|---:|---:|---|"]
        for ref in case["reference"]:
            port = "" if ref["port"] is None else f"({ref['port'][0]:.4f}, {ref['port'][1]:.4f})"
            status = ref["status"] if not ref.get("failed_rungs") else "; ".join(
                f"subcell {r['subcell']}: {r['status']} at load {r['load']:.2f}" for r in ref["failed_rungs"])
            lines.append(f"| {ref['design']} | {status} | {_f(ref['order'], 2)} | {_f(ref['uncertainty'], 4)} "
                         f"| {_f(ref['onset'], 3)} | {port} |")
        lines += ["", "| setting | failed | CPU s median | port err median | port err max | path err median "
                  "| path err max | onset err max | designer err max | shape err p90 | obj err median |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for row in case["rows"]:
            lines.append(
                f"| {row['label']} | {row['failures']} | {row['median_s']:.2f} | {_pct(row['port_error_median'])} "
                f"| {_pct(row['port_error_max'])} | {_pct(row['path_error_median'])} | {_pct(row['path_error_max'])} "
                f"| {_f(row['onset_error_max'], 3)} | {_pct(row['designer_error_max'])} "
                f"| {_pct(row['shape_error_p90'])} | {_pct(row['objective_error_median'])} |")
        lines.append("")
    return "\n".join(lines)


def _f(value, digits):
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _pct(value):
    return "–" if value is None or not math.isfinite(value) else f"{100.0 * value:.2f} %"
