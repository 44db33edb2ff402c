"""Random sweep: many random designs, one deadline each, and what went wrong.

:func:`run_sweep` analyses the draws of :func:`campaign.studies.random_designs.samples`
and keeps one :class:`Record` per design. :func:`soundness` lists what must never
happen, whatever the design: an exception escaping :func:`solver.analyze` (or caught
by it: status ``internal_error``), a NaN or infinite number anywhere in the result,
a ``converged`` result whose path stops short of full load, or an analysis that
overran its deadline by more than a grace period (a hang the cooperative deadline
did not catch). Everything else, however the physics ended, is a status.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import asdict, dataclass

import numpy as np

from solver import Status, analyze

from campaign.studies.random_designs import KINDS, samples

#: An analysis that takes longer than deadline * OVERRUN_FACTOR + OVERRUN_GRACE_S
#: seconds counts as a hang.
OVERRUN_FACTOR = 1.5
OVERRUN_GRACE_S = 2.0
#: Upper edges (s) of the time histogram's bins; the last bin is open.
TIME_BINS = (0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0)


@dataclass
class Record:
    """The outcome of one sweep analysis.

    Attributes
    ----------
    kind, index : str, int
        Family and index of the draw (``campaign.studies.random_designs.draw`` redraws it).
    status, reason : str
    seconds : float
        Wall-clock time of the call (s).
    newton_iterations : int
    load_reached : float
    volume_fraction : float or None
        None when the design was rejected before a mesh existed.
    contact : bool
        Contact ran (a disc could be reached).
    touched : bool
        A disc was active at some converged level.
    problems : list of str
        Violations of :func:`soundness` (empty for a sound result).
    """

    kind: str
    index: int
    status: str
    reason: str
    seconds: float
    newton_iterations: int
    load_reached: float
    volume_fraction: object
    contact: bool
    touched: bool
    problems: list

    def as_dict(self):
        return asdict(self)


def soundness(result, seconds, deadline):
    """What is wrong with one result regardless of the design: list of str (empty: sound)."""
    problems = []
    if result.status is Status.INTERNAL_ERROR:
        problems.append(f"internal error: {result.reason}")
    arrays = {"path": result.path, "load_factors": result.load_factors, "displacements": result.displacements,
              "nodes": result.nodes, "discs": result.discs}
    for lvl in result.contact:
        arrays["contact force"] = lvl.force
        if not math.isfinite(lvl.max_penetration):
            problems.append("non-finite contact penetration")
    for name, array in arrays.items():
        if np.size(array) and not np.all(np.isfinite(array)):
            problems.append(f"non-finite {name}")
    vf = result.volume_fraction
    if not math.isfinite(vf) and not (result.status is Status.INFEASIBLE and len(result.nodes) == 0):
        problems.append("non-finite volume fraction")
    if result.status is Status.CONVERGED:
        if len(result.load_factors) == 0 or result.load_factors[-1] < 1.0 - 1e-9:
            problems.append("converged without reaching full load")
        if len(result.path) != len(result.load_factors):
            problems.append("path and load factors differ in length")
    if seconds > deadline * OVERRUN_FACTOR + OVERRUN_GRACE_S:
        problems.append(f"overran the {deadline:g} s deadline: {seconds:.2f} s")
    return problems


def analyse_sample(scene, sample, deadline):
    """Analyse one :class:`~campaign.studies.random_designs.Sample`; never raises."""
    t0 = time.perf_counter()
    try:
        result = analyze(scene, sample.design, deadline=deadline)
    except Exception as err:  # analyze must not raise: record it as the failure it is
        seconds = time.perf_counter() - t0
        return Record(sample.kind, sample.index, "raised", f"{type(err).__name__}: {err}", seconds, 0, 0.0, None,
                      False, False, [f"analyze raised {type(err).__name__}: {err}"])
    seconds = time.perf_counter() - t0
    vf = result.volume_fraction
    return Record(
        sample.kind, sample.index, result.status.value, result.reason, seconds, int(result.newton_iterations),
        float(result.load_reached), float(vf) if math.isfinite(vf) else None, bool(result.effects.get("contact")),
        any(bool(np.any(lvl.active)) for lvl in result.contact), soundness(result, seconds, deadline),
    )


def run_sweep(scene, space, count, seed, deadline, kinds=KINDS, progress=None):
    """Analyse ``count`` draws cycling through ``kinds``.

    Parameters
    ----------
    scene : Scene
    space : DesignSpace
    count, seed : int
    deadline : float
        Wall-clock budget of each analysis (s).
    kinds : sequence of str
    progress : callable, optional
        ``progress(i, record)`` after each analysis.

    Returns
    -------
    list of Record
    """
    records = []
    for i in range(count):
        sample = samples(space, 1, seed, kinds, start=i, anchor=scene.input_point)[0]
        record = analyse_sample(scene, sample, deadline)
        records.append(record)
        if progress is not None:
            progress(i, record)
    return records


def status_histogram(records):
    """{kind: Counter(status -> count)} plus ``"all"``."""
    table = {"all": Counter(r.status for r in records)}
    for r in records:
        table.setdefault(r.kind, Counter())[r.status] += 1
    return table


def time_summary(records):
    """Median, p90, p99, max and total wall time (s) and the time histogram."""
    t = np.array([r.seconds for r in records]) if records else np.zeros(1)
    edges = np.array(TIME_BINS)
    counts = np.bincount(np.searchsorted(edges, t, side="left"), minlength=len(edges) + 1)
    return {
        "median_s": float(np.median(t)), "p90_s": float(np.percentile(t, 90)),
        "p99_s": float(np.percentile(t, 99)), "max_s": float(t.max()), "total_s": float(t.sum()),
        "bins_s": list(TIME_BINS), "bin_counts": [int(c) for c in counts],
    }


def slowest(records, count=5):
    """The ``count`` slowest records, slowest first."""
    return sorted(records, key=lambda r: -r.seconds)[:count]


def report(records, scene_name, seed, deadline, slow=5):
    """JSON-ready summary of a sweep."""
    return {
        "scene": scene_name, "seed": seed, "deadline_s": deadline, "count": len(records),
        "statuses": {k: dict(v) for k, v in status_histogram(records).items()},
        "contact_ran": sum(r.contact for r in records), "contact_touched": sum(r.touched for r in records),
        "time": time_summary(records),
        "slowest": [r.as_dict() for r in slowest(records, slow)],
        "problems": [r.as_dict() for r in records if r.problems],
    }


def markdown(summary):
    """The sweep summary as Markdown (histogram, times, slowest cases, problems)."""
    statuses = summary["statuses"]
    kinds = [k for k in KINDS if k in statuses]
    names = sorted(statuses["all"], key=lambda s: -statuses["all"][s])
    lines = [
        f"{summary['count']} designs of `{summary['scene']}`, seed {summary['seed']}, "
        f"deadline {summary['deadline_s']:g} s each; contact ran in {summary['contact_ran']}, "
        f"a disc was touched in {summary['contact_touched']}.",
        "",
        "| status | " + " | ".join(kinds) + " | all |",
        "|---|" + "---:|" * (len(kinds) + 1),
    ]
    for name in names:
        lines.append(f"| `{name}` | " + " | ".join(str(statuses[k].get(name, 0)) for k in kinds)
                     + f" | {statuses['all'][name]} |")
    t = summary["time"]
    edges = ["< " + _seconds(t["bins_s"][0])]
    edges += [f"{_seconds(a)}-{_seconds(b)}" for a, b in zip(t["bins_s"][:-1], t["bins_s"][1:])]
    edges += ["> " + _seconds(t["bins_s"][-1])]
    lines += [
        "",
        f"Time per analysis: median {t['median_s']:.3f} s, p90 {t['p90_s']:.3f} s, p99 {t['p99_s']:.3f} s, "
        f"max {t['max_s']:.2f} s; {t['total_s']:.0f} s in all.",
        "",
        "| time | " + " | ".join(edges) + " |",
        "|---|" + "---:|" * len(edges),
        "| analyses | " + " | ".join(str(c) for c in t["bin_counts"]) + " |",
        "",
        "Slowest cases:",
        "",
        "| draw | status | s | Newton it | load reached | reason |",
        "|---|---|---:|---:|---:|---|",
    ]
    for r in summary["slowest"]:
        lines.append(f"| {r['kind']}#{r['index']} | `{r['status']}` | {r['seconds']:.2f} | "
                     f"{r['newton_iterations']} | {r['load_reached']:.3f} | {r['reason'][:90]} |")
    problems = summary["problems"]
    lines += ["", f"Unsound results (exception, NaN, incomplete converged path, hang): {len(problems)}."]
    for r in problems:
        lines.append(f"* {r['kind']}#{r['index']}: {'; '.join(r['problems'])}")
    return "\n".join(lines)


def _seconds(value):
    return f"{value * 1e3:.0f} ms" if value < 1 else f"{value:g} s"
