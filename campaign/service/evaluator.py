"""Task -> Evaluation: the only code that runs on workers.

Two evaluators share one contract, ``evaluator(task, deadline_s) -> Evaluation``:

* :class:`SolverEvaluator` runs ``solver.analyze`` and scores the result with
  :func:`campaign.search.objective.score_result`;
* :class:`SyntheticEvaluator` is a deterministic stand-in with a tunable cost
  and fault injection, for tests and the scaling benchmark.

:func:`evaluate` wraps either so that nothing escapes: an exception becomes
status ``"error"`` with a short message, a NaN objective ``"non_finite"``, and
an evaluation that overran its deadline ``"timeout"``. A worker therefore
never dies from a Python exception.

Everything an evaluator returns is a pure function of the task (the design and
which scene/target it is for), never of the worker, so results and digests do
not depend on how many ranks ran them. The only exception is a timeout (the
deadline is measured, not counted), which the store flags.

The deadline is measured on the evaluating thread's CPU time by default
(``evaluation.deadline_clock: cpu``): other processes and threads on the machine
do not shorten it, so an outcome does not depend on the load of the moment.
``wall`` measures it on the wall clock, as a budget of elapsed time.
"""

from __future__ import annotations

import hashlib
import math
import os
import time
from dataclasses import dataclass

import numpy as np

from campaign.search.chain import Evaluation
from campaign.service.config import DEADLINE_CLOCKS

#: Status of an evaluation that produced a usable objective.
OK = "converged"
#: Status of a design rejected before any FE work (the solver's ``Status.INFEASIBLE``).
INFEASIBLE = "infeasible"
#: Statuses added by this module on top of the solver's and objective's.
ERROR, NON_FINITE, TIMEOUT = "error", "non_finite", "timeout"
#: Statuses a transport gives a task whose worker died (``crashed``: it was
#: evaluating it; ``lost``: it only held it in its queue) or was killed past
#: ``evaluation.kill_after_s`` (``hung``).
CRASHED, HUNG, LOST = "crashed", "hung", "lost"

#: Longest failure message kept per evaluation (characters).
MESSAGE_CHARS = 200
#: Cooperative budget (s) of a best design's verification analysis, at least.
VERIFY_DEADLINE_S = 600.0

#: Deadline of a synthetic evaluation when the config sets none (s).
SYNTHETIC_DEADLINE_S = 60.0
#: Exit code of a process ended by the synthetic ``exit`` fault.
SYNTHETIC_EXIT_CODE = 77



def deadline_clock(name):
    """The clock (a callable returning s) a deadline named ``name`` is measured on.

    ``cpu``: :func:`time.thread_time`, the CPU time of the calling thread only, so the
    master's own evaluating thread is not charged for the master loop (and an MPI
    worker not for its heartbeat thread). ``wall``: :func:`time.monotonic`.
    """
    if name not in DEADLINE_CLOCKS:
        raise ValueError(f"deadline clock must be one of {DEADLINE_CLOCKS}, got {name!r}")
    return time.thread_time if name == "cpu" else time.monotonic


@dataclass
class Task:
    """One candidate to evaluate, as sent to a worker.

    Attributes
    ----------
    eval_id : int
        Master-side serial number (unique within a run, not deterministic).
    chain_id, step : int
        Which chain and step the candidate is for.
    masks : ndarray, shape (m, 5)
    load : float
    scene, target : int
        Indices into the campaign's scene and target lists.
    detail : bool
        Also return the mesh, displacements and contact history (used once per
        chain for its best design).
    parent : int or None
        ``Candidate.parent``, echoed in the Evaluation so that the chain can
        recognise outcomes of superseded proposals.
    verify_subcell : int
        0: analyse at the search fidelity. k >= 1 (with ``detail``): the verification of a
        best design, analysed with ``fidelity.subcell`` k and returned as ``extra["verified"]``.
    threshold : float
        The objective the candidate must beat (``Candidate.threshold``); with screening
        (``evaluation.screen_margin``) a candidate whose screening objective exceeds it by
        more than the margin is rejected on that analysis alone.
    """

    eval_id: int
    chain_id: int
    step: int
    masks: np.ndarray
    load: float
    scene: int
    target: int
    detail: bool = False
    parent: int | None = None
    verify_subcell: int = 0
    threshold: float = math.inf


def evaluate(evaluator, task, deadline_s):
    """Run ``evaluator`` on ``task``; never raises.

    Returns
    -------
    Evaluation
        ``extra`` always holds ``message`` (str), ``t_start`` and ``t_end``
        (wall clock, s) besides what the evaluator put there.
    """
    t_start = time.time()
    try:
        ev = evaluator(task, deadline_s)
        if ev.objective is not None and not math.isfinite(ev.objective):
            ev = _failed(task, NON_FINITE, f"objective is {ev.objective}", ev.extra)
    except Exception as err:  # noqa: BLE001 - the point is that nothing escapes
        ev = _failed(task, ERROR, f"{type(err).__name__}: {err}")
    ev.extra.setdefault("message", "")
    ev.extra["message"] = str(ev.extra["message"])[:MESSAGE_CHARS]
    ev.extra["t_start"], ev.extra["t_end"] = t_start, time.time()
    return ev


def failed_evaluation(task, status, message, worker, wall_clock=""):
    """The outcome a transport reports for a task its worker could not finish (e.g. ``crashed``).

    ``wall_clock``: the config key whose wall-clock limit decided this outcome (e.g.
    ``parallel.heartbeat_timeout_s`` for a rank declared dead by silence), empty when the
    outcome is a fact (a process that exited). Kept in ``extra["wall_clock"]``, so that the
    scheduler can mark a store that consumes it not reproducible and say why.
    """
    now = time.time()
    extra = {"worker": worker, "eval_id": task.eval_id, "t_start": math.nan, "t_end": now}
    if wall_clock:
        extra["wall_clock"] = wall_clock
    return _failed(task, status, message, extra)


def _failed(task, status, message, extra=None):
    extra = dict(extra or {})
    extra["message"] = message
    return Evaluation(task.chain_id, task.step, status, None, None, extra, task.parent)


# -- real evaluator ---------------------------------------------------------
class SolverEvaluator:
    """FE + contact analysis of a design, scored against the chain's target.

    Parameters
    ----------
    scenes : list of solver.Scene
    targets : list of TargetPath
    weights : ObjectiveWeights
    verify_deadline_s : float
        Cooperative deadline (s) of a best design's verification, at least (``evaluation.verify_deadline_s``).
    screen_margin : float or None
        ``evaluation.screen_margin``: screen candidates at one element per cell first (None: never).
    clock : {"cpu", "wall"}
        ``evaluation.deadline_clock``: what the deadlines are measured on (see :func:`deadline_clock`).
    """

    def __init__(self, scenes, targets, weights, verify_deadline_s=VERIFY_DEADLINE_S, screen_margin=None,
                 clock="cpu"):
        self.scenes, self.targets, self.weights = scenes, targets, weights
        self.verify_deadline_s, self.screen_margin = verify_deadline_s, screen_margin
        self.clock = deadline_clock(clock)

    def __call__(self, task, deadline_s):
        import solver

        scene = self.scenes[task.scene]
        screened = self._screened(scene, task, deadline_s)
        if screened is not None:
            return screened
        if task.verify_subcell:
            scene = scene.with_changes(fidelity={"subcell": int(task.verify_subcell)})
            deadline_s = max(deadline_s or scene.limits.deadline, self.verify_deadline_s)
        cpu = time.process_time()
        result = solver.analyze(scene, solver.Design(task.masks, task.load), deadline=deadline_s, clock=self.clock)
        status, objective, terms = self._scored(scene, result, task)
        # A design scored at a prefix of its path (objective.best_prefix) is that prefix at
        # that fraction of its load: the path stored with it is the prefix.
        levels = terms.levels if terms is not None else None
        extra = {
            "path": np.asarray(result.path, dtype=float)[:levels],
            "volume_fraction": float(result.volume_fraction),
            "message": result.reason,
            "timings": dict(result.timings),
        }
        scale = terms.load_fraction if terms is not None else 1.0
        terms = terms.as_dict() if terms else None
        if task.verify_subcell:
            extra["verified"] = verified_record(task, result, status, objective, terms, time.process_time() - cpu)
        elif task.detail:
            extra["detail"] = solver_detail(result)
        return Evaluation(task.chain_id, task.step, status, objective, terms, extra, task.parent, scale)

    def _scored(self, scene, result, task):
        from dataclasses import replace

        from campaign.search.objective import score_result

        # A best design's re-analysis and verification score the design as it is, at its
        # own load (already the end of its best prefix): no prefix of their own.
        weights = replace(self.weights, best_prefix=False) if task.detail or task.verify_subcell else self.weights
        status, objective, terms = score_result(result, self.targets[task.target], weights)
        if _crossing_status(scene, result, status) != status:
            return SELF_CROSSING, None, None
        return status, objective, terms

    def _screened(self, scene, task, deadline_s):
        """The screening analysis (the search fidelity with one element per cell, ``fidelity.subcell`` 0),
        as the outcome when it rejects the candidate (None: not screened, or it passes to the search
        fidelity's analysis).

        A candidate is screened out when its screening analysis fails or its objective there
        exceeds ``threshold * (1 + screen_margin)`` (objectives are non-negative sums of terms).
        """
        import solver

        if self.screen_margin is None or task.detail or not math.isfinite(task.threshold):
            return None
        scene = scene.with_changes(fidelity={"subcell": 0})
        result = solver.analyze(scene, solver.Design(task.masks, task.load), deadline=deadline_s, clock=self.clock)
        status, objective, terms = self._scored(scene, result, task)
        limit = task.threshold * (1.0 + self.screen_margin)
        if status == OK and objective <= limit:
            return None
        message = (f"screened out at subcell {scene.fidelity.subcell}: " +
                   (f"objective {objective:.6g} > {limit:.6g}" if status == OK else f"{status}: {result.reason}"))
        extra = {"path": np.asarray(result.path, dtype=float), "volume_fraction": float(result.volume_fraction),
                 "message": message, "timings": dict(result.timings), "screened": True}
        # Converged with an objective above the threshold: the chain rejects it as it would any worse design.
        return Evaluation(task.chain_id, task.step, status, objective if status == OK else None,
                          terms.as_dict() if terms else None, extra, task.parent)

    def warm_up(self):
        """Compile (or load from the numba cache) every solver kernel once.

        Uses ``solver.warm_up()`` when the solver offers one; otherwise analyses
        an all-solid design and one with a contact disc in the middle of the
        first scene, which between them reach the FE and the contact kernels.
        """
        import solver

        if hasattr(solver, "warm_up"):
            solver.warm_up()
            return
        scene = self.scenes[0]
        x0, y0, x1, y1 = scene.mesh.bounds
        r = 2.0 * scene.cell_radius
        disc = np.array([[0.5 * (x0 + x1), 0.5 * (y0 + y1), r, 1.0, 0.5]])
        for masks in (np.zeros((0, 5)), disc):
            solver.analyze(scene, solver.Design(masks, 1.0), deadline=scene.limits.deadline)


def verified_record(task, result, status, objective, terms, cpu_s):
    """What the store keeps of a verification analysis (``ChainRecord.verified``)."""
    return {
        "step": int(task.step), "subcell": int(task.verify_subcell), "status": status,
        "message": str(result.reason)[:MESSAGE_CHARS],
        "objective": math.nan if objective is None else float(objective),
        "terms": {k: float(v) for k, v in (terms or {}).items()},
        "path": np.asarray(result.path, dtype=float).reshape(-1, 2),
        "load_factors": np.asarray(result.load_factors, dtype=float),
        "onset": result.contact_onset,
        "volume_fraction": float(result.volume_fraction),
        "newton_iterations": int(result.newton_iterations),
        "cpu_s": float(cpu_s),
    }


def solver_detail(result):
    """Mesh, displacements and contact history of one analysis, as plain arrays."""
    contact = result.contact
    k = len(result.discs)

    def stack(name, shape, dtype=float):
        rows = [np.asarray(getattr(level, name), dtype=dtype).reshape(shape) for level in contact]
        return np.stack(rows) if rows else np.zeros((0, *shape), dtype=dtype)

    return {
        "nodes": np.asarray(result.nodes, dtype=float),
        "cells": np.asarray(result.cells, dtype=np.int64),
        "displacements": np.asarray(result.displacements, dtype=float),
        "discs": np.asarray(result.discs, dtype=float).reshape(-1, 3),
        "load_factors": np.asarray(result.load_factors, dtype=float),
        "contact_active": stack("active", (k,), bool),
        "contact_force": stack("force", (k, 2)),
        "contact_stick": stack("stick", (k,), np.int8),
        "contact_max_penetration": np.array([lv.max_penetration for lv in contact], dtype=float),
        "dropped_discs": np.asarray(getattr(result, "dropped_discs", np.zeros(0)), dtype=np.int64),
        **_self_contact_detail(result),
    }


def _self_contact_detail(result):
    """Self-contact per level: touching nodes (n+1, p), normal force (N), penetration
    (mm), and the crossing boundary-edge pairs per level (n+1,), all levels present."""
    n, p = len(result.load_factors), len(result.nodes)
    levels = list(getattr(result, "self_contact", []))[:n]
    touching = np.zeros((n, p), dtype=bool)
    force, penetration = np.zeros(n), np.zeros(n)
    for i, level in enumerate(levels):
        touching[i], force[i], penetration[i] = level.touching, level.normal_force, level.max_penetration
    crossings = np.asarray(getattr(result, "crossings", np.zeros(0)), dtype=np.int64).reshape(-1)
    if len(crossings) != n:
        crossings = np.zeros(n, dtype=np.int64)
    return {
        "self_contact_active": touching,
        "self_contact_force": force,
        "self_contact_max_penetration": penetration,
        "crossings": crossings,
    }


#: Evaluation status of a result that crosses itself although self-contact ran.
SELF_CROSSING = "self_crossing"


def _crossing_status(scene, result, status):
    """A converged analysis with self-contact whose boundary crosses itself is rejected.

    The solver's stepping refuses such levels (docs/contact.md, "Crossings"), so this
    only guards the campaign's promise: with ``self_contact`` auto or on, no best
    design passes through itself. With ``off`` (the paper's model) it is only flagged.
    """
    if status == "converged" and scene.effects.self_contact != "off" and result.crosses_itself:
        return SELF_CROSSING
    return status


# -- synthetic evaluator ----------------------------------------------------
class SyntheticEvaluator:
    """A deterministic analytic objective with a tunable cost and faults.

    The objective is the mean squared distance of the design's masks from a
    target layout drawn from the target index, plus a load term, so a hill
    climber makes steady progress on it. Cost, jitter and faults are functions
    of the design's bytes, so a candidate behaves identically on any worker.

    Parameters
    ----------
    cost_s : float
        Mean evaluation time (s).
    jitter : float
        Relative spread of the cost, in [0, 1]: cost_s * (1 +- jitter).
    work : {"spin", "sleep"}
        ``spin`` burns CPU holding the GIL like real Python/numba code does;
        ``sleep`` idles (useful to oversubscribe cores in scaling studies).
    fault : {"none", "raise", "nan", "sleep", "exit", "hang", "infeasible"}
        What a faulty candidate does: raise an exception, return NaN, sleep
        ``fault_sleep_s`` (cooperatively, so it ends as a timeout), end the
        process at once (``os._exit``, like a segfault), sleep
        ``fault_sleep_s`` ignoring the deadline (like a hung native call) or
        come back ``infeasible`` at once (a design rejected before FE work).
    fault_fraction : float
        Fraction of candidates that are faulty (chosen by design hash).
    fault_sleep_s : float

    With ``clock`` ``cpu`` (``evaluation.deadline_clock``, set by :func:`build_evaluator`) a
    ``spin`` costs CPU seconds of this thread and a ``sleep`` the seconds it asked to sleep
    (it stands for work done elsewhere), and the deadline is measured on the same count: a
    synthetic evaluation then times out, or not, whatever the load. ``wall``: both are wall
    seconds.
    """

    #: ``evaluation.screen_margin`` (None: no screening); set by :func:`build_evaluator`.
    screen_margin = None
    #: ``evaluation.deadline_clock``; set by :func:`build_evaluator`.
    clock = "cpu"

    def __init__(self, cost_s=0.0, jitter=0.5, work="spin", fault="none", fault_fraction=0.0, fault_sleep_s=3600.0):
        self.cost_s, self.jitter, self.work = cost_s, jitter, work
        self.fault, self.fault_fraction, self.fault_sleep_s = fault, fault_fraction, fault_sleep_s

    @classmethod
    def from_config(cls, section):
        return cls(**section)

    def __call__(self, task, deadline_s):
        meter = WorkMeter(self.clock, SYNTHETIC_DEADLINE_S if deadline_s is None else deadline_s)
        u_cost, u_fault = _uniforms(task)
        faulty = u_fault < self.fault_fraction
        if faulty and self.fault == "raise":
            raise RuntimeError(f"synthetic fault in chain {task.chain_id} step {task.step}")
        if faulty and self.fault == "exit":
            os._exit(SYNTHETIC_EXIT_CODE)
        if faulty and self.fault == "infeasible":
            return _failed(task, INFEASIBLE, "synthetic infeasible design")
        if faulty and self.fault == "hang":
            time.sleep(self.fault_sleep_s)
        if faulty and self.fault == "sleep":
            if meter.spend(self.fault_sleep_s, "sleep"):
                return _failed(task, TIMEOUT, f"deadline of {deadline_s} s passed (synthetic sleep)")
        if meter.spend(self.cost_s * (1.0 + self.jitter * (2.0 * u_cost - 1.0)), self.work):
            return _failed(task, TIMEOUT, f"deadline of {deadline_s} s passed")
        terms = synthetic_terms(task.masks, task.load, task.target)
        objective = float("nan") if faulty and self.fault == "nan" else terms["total"]
        extra = {"path": synthetic_path(task.masks, task.load), "volume_fraction": synthetic_volume(task.masks)}
        # Screening: a cheaper objective off by up to 30 %, deterministic per candidate.
        screen = terms["total"] * (1.0 + 0.3 * (2.0 * u_cost - 1.0))
        if self.screen_margin is not None and not task.detail and screen > task.threshold * (1.0 + self.screen_margin):
            extra.update(message=f"screened out: objective {screen:.6g}", screened=True)
            return Evaluation(task.chain_id, task.step, OK, screen, dict(terms, total=screen), extra, task.parent)
        if task.verify_subcell:
            extra["verified"] = synthetic_verified(task, objective, terms, extra["path"])
        elif task.detail:
            extra["detail"] = synthetic_detail(task.masks, task.load)
        return Evaluation(task.chain_id, task.step, OK, objective, terms, extra, task.parent)

    def warm_up(self):
        """Nothing to compile."""


def synthetic_terms(masks, load, target):
    """Objective terms of the synthetic problem (see :class:`SyntheticEvaluator`)."""
    masks = np.asarray(masks, dtype=float).reshape(-1, 5)
    rng = np.random.default_rng(np.random.SeedSequence(entropy=20160601, spawn_key=(int(target),)))
    goal = rng.uniform(0.0, 10.0, size=masks.shape)  # (m, 5) target layout
    shape = float(np.mean((masks[:, :3] - goal[:, :3]) ** 2)) if len(masks) else 0.0
    wanted_load = 500.0 * (1.0 + target)
    load_term = ((float(load) - wanted_load) / 1000.0) ** 2
    return {"shape": shape, "load": load_term, "total": shape + load_term}


def synthetic_path(masks, load, points=11):
    """A smooth made-up output path (mm), shape (points, 2)."""
    masks = np.asarray(masks, dtype=float).reshape(-1, 5)
    c = masks[:, :2].mean(axis=0) if len(masks) else np.zeros(2)
    t = np.linspace(0.0, 1.0, points)[:, None]
    return np.hstack([t * c[0] * 1e-2 * np.sign(load or 1.0), (t**2) * c[1] * 1e-2])


def synthetic_volume(masks):
    masks = np.asarray(masks, dtype=float).reshape(-1, 5)
    return float(1.0 / (1.0 + np.sum(masks[:, 2] ** 2) / 100.0)) if len(masks) else 1.0


def synthetic_verified(task, objective, terms, path):
    """A made-up verification: the same path 10 % longer, as a softer model would give it."""
    factors = np.linspace(0.0, 1.0, len(path))
    return {"step": int(task.step), "subcell": int(task.verify_subcell), "status": OK, "message": "",
            "objective": float(objective), "terms": dict(terms), "path": 1.1 * path, "load_factors": factors,
            "onset": math.nan, "volume_fraction": synthetic_volume(task.masks), "newton_iterations": 0,
            "cpu_s": 0.0}


def synthetic_detail(masks, load):
    """A tiny made-up mesh and contact history with the shapes of the real one."""
    path = synthetic_path(masks, load)
    nodes = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, -0.5], [0.5, 1.5]])
    displacements = path[:, None, :] * np.linspace(0.0, 1.0, len(nodes))[None, :, None]  # (n+1, 6, 2)
    n = len(path)
    return {
        "nodes": nodes,
        "cells": np.array([[0, 4, 1, 2, 5, 3]], dtype=np.int64),
        "displacements": displacements,
        "discs": np.zeros((1, 3)) + [2.0, 0.5, 0.3],
        "load_factors": np.linspace(0.0, 1.0, n),
        "contact_active": np.arange(n)[:, None] >= n // 2,
        "contact_force": np.zeros((n, 1, 2)),
        "contact_stick": np.ones((n, 1), dtype=np.int8),
        "contact_max_penetration": np.zeros(n),
        "self_contact_active": np.zeros((n, len(nodes)), dtype=bool),
        "self_contact_force": np.zeros(n),
        "self_contact_max_penetration": np.zeros(n),
        "crossings": np.zeros(n, dtype=np.int64),
    }


def _uniforms(task):
    """Two numbers in [0, 1) fixed by the candidate's design (and nothing else)."""
    digest = hashlib.sha256(np.ascontiguousarray(task.masks, dtype=float).tobytes())
    digest.update(np.float64(task.load).tobytes())
    raw = digest.digest()
    return int.from_bytes(raw[:8], "little") / 2**64, int.from_bytes(raw[8:16], "little") / 2**64


class WorkMeter:
    """The synthetic evaluation's work and its deadline, counted on one clock.

    Parameters
    ----------
    clock : {"cpu", "wall"}
        ``cpu``: this thread's CPU time plus the seconds asked to sleep; ``wall``: the wall clock.
    budget_s : float
        The deadline, in seconds of work after the meter was made.
    """

    #: Longest spin (s of work) and sleep (s) between two looks at the deadline.
    SPIN_CHUNK_S, SLEEP_CHUNK_S = 0.01, 0.05

    def __init__(self, clock, budget_s):
        self._clock = deadline_clock(clock)
        self._counts_sleep = clock == "cpu"  # the CPU clock does not see a sleep: count it by hand
        self.slept = 0.0
        self.deadline = self.now() + budget_s

    def now(self):
        """Seconds of work on the meter's clock."""
        return self._clock() + self.slept

    def spend(self, seconds, work):
        """Spend ``seconds`` of work spinning or sleeping; True if the deadline cut it short."""
        end = self.now() + max(0.0, seconds)
        while True:
            now = self.now()
            if now >= self.deadline and now < end:
                return True
            if now >= end:
                return False
            if work == "spin":
                self._spin_until(min(end, self.deadline, now + self.SPIN_CHUNK_S))
            else:
                nap = min(end, self.deadline, now + self.SLEEP_CHUNK_S) - now
                time.sleep(nap)
                if self._counts_sleep:
                    self.slept += nap

    def _spin_until(self, t):
        x = 0
        while self.now() < t:
            x += 1  # pure-Python work: holds the GIL like interpreted solver code
        return x


# -- construction from the broadcast config ---------------------------------
def build_evaluator(config):
    """The evaluator a worker needs for ``config`` (built on every rank).

    Scenes and targets are parsed from the texts carried by the config, so
    workers never touch the file system for them.
    """
    if config.evaluator == "synthetic":
        synthetic = SyntheticEvaluator.from_config(config.data["synthetic"])
        synthetic.screen_margin = config.data["evaluation"]["screen_margin"]
        synthetic.clock = config.data["evaluation"]["deadline_clock"]
        return synthetic
    import solver
    from campaign.search.objective import ObjectiveWeights

    from campaign.service.config import campaign_scene, load_target

    chains = config.data["chains"]
    scenes = [campaign_scene(config.data, solver.Scene.from_mapping(config.parsed_file(p), source=p))
              for p in chains["scenes"]]
    targets = [load_target(config, p) for p in chains["targets"]]
    weights = ObjectiveWeights.from_mapping(config.data["objective"], source=config.source)
    evaluation = config.data["evaluation"]
    return SolverEvaluator(scenes, targets, weights, evaluation["verify_deadline_s"], evaluation["screen_margin"],
                           evaluation["deadline_clock"])
