"""What a campaign store holds, as plain data: the numbers behind ``ccm-campaign report``.

Everything here reads a :class:`~campaign.service.store.CampaignState` (one published
snapshot of the store) and returns plain Python values (dicts, lists, floats,
numpy arrays for geometry); nothing prints, draws or re-runs an analysis.
Rendering is in :mod:`campaign.cli.report` (terminal), :mod:`campaign.report.figures`
(matplotlib) and :mod:`campaign.report.html`.

A few numbers the store does not hold directly are derived without any FE
work: the volume fraction of a best design is the summed area of its smoothed
cells (``/chains/N/detail``, or the continuum rebuilt from its masks when the
detail is missing) over the region area, exactly as the solver computes it;
the synthetic evaluator's volume is its own formula.
"""

from __future__ import annotations

import json
import math
import os
import socket
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from campaign.search.path_error import kink_vertices
from campaign.service.evaluator import INFEASIBLE, OK

#: Store statuses after which no writer will touch the store again (until a --resume).
FINAL_STATUSES = ("complete", "interrupted", "circuit_breaker", "aborted", "worker_lost")

#: The objective's terms, in the order of :class:`campaign.search.objective.ObjectiveTerms`.
TERMS = ("shape_a", "shape_b", "length", "orientation", "volume", "position", "turning")


# -- campaign ---------------------------------------------------------------
def writer_info(store_path):
    """The run lock of ``store_path`` and whether its process is alive.

    Returns
    -------
    dict or None
        ``{"host", "pid", "started", "alive"}``; ``alive`` is True or False for
        a writer on this host and None (unknown) for one on another host.
        None when there is no (readable) lock, i.e. no writer.
    """
    try:
        with open(os.fspath(store_path) + ".lock") as fh:
            info = json.load(fh)
    except (OSError, ValueError):
        return None
    if not isinstance(info, dict):
        return None
    pid = info.get("pid")
    if info.get("host") != socket.gethostname() or not isinstance(pid, int):
        return {**info, "alive": None}
    try:
        os.kill(pid, 0)
        alive = True
    except ProcessLookupError:
        alive = False
    except PermissionError:
        alive = True
    return {**info, "alive": alive}


def run_state(status, writer):
    """What a reader should call the campaign: its store status and the writer's liveness.

    Parameters
    ----------
    status : str
        The store's ``status`` attribute.
    writer : dict or None
        :func:`writer_info` of the store.

    Returns
    -------
    state : str
        ``complete``, ``running``, ``interrupted``, ``circuit_breaker``,
        ``aborted`` or ``new``. A store left ``running`` by a writer that is
        gone (``kill -9``, node failure) is ``interrupted``.
    note : str
        One sentence for a human, empty when there is nothing to add.
    """
    if status == "running":
        if writer is not None and writer.get("alive") is not False:
            where = f"pid {writer.get('pid')} on {writer.get('host')}"
            if writer.get("alive") is None:
                return "running", f"a run ({where}) holds the lock; it cannot be checked from this host"
            return "running", f"being written by {where}; this is its last checkpoint"
        return "interrupted", ("not finished: the writer stopped without a final checkpoint (killed?); "
                               "the store holds its last periodic checkpoint")
    notes = {
        "interrupted": "not finished: stopped before every chain reached its budget",
        "circuit_breaker": "stopped by the circuit breaker: almost every step of a chain failed",
        "aborted": "stopped by an internal error",
        "worker_lost": "not finished: a worker died or hung and could not be replaced (resume with --resume)",
        "new": "no checkpoint with results yet",
    }
    return status, notes.get(status, "")


def campaign_summary(state, store_path=None, min_feature=None):
    """The campaign and every chain as plain, JSON-ready data.

    Parameters
    ----------
    state : CampaignState
    store_path : str, optional
        Used to look at the run lock (is a writer still alive?).
    min_feature : float, optional
        Process minimum (mm) the fabrication check of every best design is held to.

    Returns
    -------
    dict
        Campaign keys (``name``, ``status``, ``state``, ``interrupted``,
        ``finished``, ``evaluations``, ``wall_time_s``, ``evaluations_per_s``,
        ``status_counts``, ...) and ``chains``: one :func:`chain_summary` each.
    """
    meta = state.meta
    writer = writer_info(store_path) if store_path else None
    label, note = run_state(meta.get("status", ""), writer)
    cols = state.evaluations.columns
    elapsed = float(meta.get("elapsed_s", 0.0))
    n_eval = len(state.evaluations)
    runs = meta.get("runs") or []
    last = runs[-1] if runs else {}
    context = ChainContext(state, min_feature)
    chains = [chain_summary(rec, context) for rec in state.chains]
    for row, hops in zip(chains, best_lineages(state.chains)):
        row["lineage"] = hops
        row["family"] = hops[-1]["chain"]
    if meta.get("evaluator") != "synthetic":
        for row, rec in zip(chains, state.chains):
            row["time_to_path_error"] = time_to_path_error(rec, context, cols)
    families = family_counts(chains)
    used = np.asarray(cols["used"], dtype=bool)
    detail = np.asarray(cols["detail"], dtype=bool)
    return {
        "name": meta.get("name", ""),
        "status": meta.get("status", ""),
        "state": label,
        "state_note": note,
        "interrupted": label == "interrupted",
        "finished": label == "complete",
        "message": meta.get("message", ""),
        "config_source": meta.get("config_source", ""),
        "config_sha256": meta.get("config_sha256", ""),
        "physics_sha256": meta.get("physics_sha256", ""),
        **made_with(meta),
        "evaluator": meta.get("evaluator", ""),
        "campaign_seed": meta.get("campaign_seed"),
        "created": meta.get("created"),
        "updated": meta.get("updated"),
        "reproducible": bool(meta.get("reproducible", True)),
        # which verdicts a clock decided (named by the scheduler; stores before it name none)
        "wall_clock_verdicts": [str(v) for v in meta.get("wall_clock_verdicts", [])],
        "wall_clock_verdict_count": int(meta.get("wall_clock_verdict_count", 0)),
        "runs": len(runs),
        "last_run": last,
        "ranks": _ranks(last),
        "writer": writer,
        "evaluations": n_eval,
        "evaluations_consumed": int(np.count_nonzero(used)),
        "evaluations_discarded": int(np.count_nonzero(~used & ~detail)),
        "evaluations_detail": int(np.count_nonzero(detail)),
        "wall_time_s": elapsed,
        "evaluations_per_s": n_eval / elapsed if elapsed > 0 else 0.0,
        "status_counts": dict(sorted(Counter(str(s) for s in cols["status"]).items())),
        **evaluation_time(cols, consumed_status_counts(state)),
        "n_chains": len(chains),
        "chains_done": sum(1 for c in chains if c["done"]),
        "steps": sum(c["steps"] for c in chains),
        "budget": sum(c["budget"] for c in chains),
        "best_chain": _best_chain(chains),
        "families": families,
        "chains": chains,
    }


def made_with(meta):
    """``versions`` the store was made with (its last run) and ``version_changes`` to this install.

    Digests and paths are reproduced bit for bit under the same versions
    (``requirements.lock``); another numpy, numba or llvmlite may change round-off.
    """
    from campaign.service.store import package_versions, version_changes

    recorded = dict(meta.get("versions") or {})
    return {"versions": recorded,
            "version_changes": version_changes(recorded, package_versions()) if recorded else []}


def versions_text(s):
    """``python 3.11.7, numpy 2.4.6, ...`` (the store's versions, code hash shortened)."""
    v = s.get("versions") or {}
    parts = [f"{k} {v[k]}" for k in v if k not in ("code_sha256", "ccm-campaign") and v[k]]
    code = f"ccm-campaign {v.get('ccm-campaign') or '?'} (code {str(v.get('code_sha256', ''))[:12] or '?'})"
    return ", ".join([code, *parts]) if v else "not recorded"


def best_lineages(records):
    """Where each chain's best design comes from, through the portfolio's migrations.

    A chain that adopted another chain's best design at a checkpoint (``migrations`` in
    its state) and found its own best at or after that checkpoint, with no restart in
    between, carries the donor's lineage: the donor's best design as it stood at the
    checkpoint, and so on back to a chain whose best descends from its own start (or
    restart). Replicas of a target that end in one family count as one attempt.

    Parameters
    ----------
    records : list of ChainRecord

    Returns
    -------
    list of list of dict
        Per chain, the hops ``{"chain": id, "step": step}`` from its best design (step
        where it was found) back to the family's root, the root last.
    """
    by_id = {rec.chain_id: rec for rec in records}
    longest = 1 + sum(len(_migrations(rec)) for rec in records)  # each hop follows one migration
    out = []
    for rec in records:
        best = rec.best or {}
        hops = [{"chain": rec.chain_id, "step": int(best.get("step", -1))}]
        while len(hops) < longest:
            donor = _donor_at(by_id[hops[-1]["chain"]], hops[-1]["step"], by_id)
            if donor is None:
                break
            hops.append(donor)
        out.append(hops)
    return out


def family_counts(chains):
    """Best designs with a path error, their families, and those meeting the bar (and theirs).

    Parameters
    ----------
    chains : list of dict
        :func:`chain_summary` rows with ``family``.

    Returns
    -------
    dict
        ``designs``, ``families``, ``meeting``, ``meeting_families`` (int).
    """
    rows = [c for c in chains if c.get("path_error")]
    meeting = [c for c in rows if all(c["path_error"]["meets"].values())]
    return {"designs": len(rows), "families": len({c["family"] for c in rows}),
            "meeting": len(meeting), "meeting_families": len({c["family"] for c in meeting})}


def _migrations(rec):
    return np.asarray((rec.state or {}).get("migrations", np.zeros((0, 2))), dtype=np.int64).reshape(-1, 2)


def _donor_at(rec, step, by_id):
    """The donor hop of the design ``rec`` found at ``step``, or None if it is the chain's own."""
    moves = _migrations(rec)
    moves = moves[moves[:, 0] <= step] if step >= 0 else moves[:0]
    if len(moves) == 0:
        return None
    checkpoint, donor_id = (int(v) for v in moves[-1])  # checkpoints are >= 1
    epoch = _first_steps(rec, "epoch", step + 1)
    if len(epoch) == step + 1 and epoch[step] != epoch[checkpoint - 1]:
        return None  # a restart after the migration: the design descends from the redraw
    donor = by_id.get(donor_id)
    best = _first_steps(donor, "best_objective", checkpoint) if donor is not None else ()
    if len(best) < checkpoint:
        return None
    found = int(np.flatnonzero(best == best[-1])[0])  # when the donor's best at the checkpoint was found
    return {"chain": donor_id, "step": found}


def _first_steps(rec, name, stop):
    """Steps 0 to ``stop`` - 1 of a history column (none if the record does not hold step 0)."""
    values = np.asarray(rec.history.get(name, ()))
    return values[:0] if int(getattr(rec, "history_offset", 0)) > 0 else values[:stop]


def _ranks(run):
    """Processes of a run: MPI size, or the pool's workers plus the master."""
    if run.get("mpi_size"):
        return int(run["mpi_size"])
    if run.get("transport") == "processes":
        return int(run.get("workers", 0)) + 1
    return 1 if run else 0


def _best_chain(chains):
    scored = [c for c in chains if _finite(c["best_objective"])]
    return min(scored, key=lambda c: (c["best_objective"], c["id"]))["id"] if scored else None


# -- chains -----------------------------------------------------------------
class ChainContext:
    """Per-campaign things a chain summary needs, parsed once: scenes, targets, weights.

    Parsing a scene imports the solver (about half a second), so it is done
    lazily and only for stores of the real evaluator or for figures.
    """

    def __init__(self, state, min_feature=None):
        self.state = state
        #: Process minimum (mm) of the fabrication checks (None: no verdict).
        self.min_feature = min_feature
        self.scene_paths = [p for p, _ in state.inputs["scenes"]]
        self.target_paths = [p for p, _ in state.inputs["targets"]]
        self.evaluator = state.meta.get("evaluator", "")
        self._scenes, self._targets = {}, {}
        #: chain id -> :func:`analysed_best` of its best design (best designs do not change in a report).
        self.analysed = {}

    def scene(self, index):
        """The :class:`solver.Scene` of scene ``index``, from the text kept in the store."""
        if index not in self._scenes:
            from solver import Scene
            from solver.inputs.yamlio import parse_yaml_text

            from campaign.service.config import campaign_scene

            path, text = self.state.inputs["scenes"][index]
            scene = Scene.from_mapping(parse_yaml_text(text, path), source=path)
            self._scenes[index] = campaign_scene(self.config(), scene)
        return self._scenes[index]

    def scene_text(self, index):
        return self.state.inputs["scenes"][index][1]

    def target(self, index):
        """The :class:`~campaign.search.targets.TargetPath` of target ``index``."""
        if index not in self._targets:
            from solver.inputs.yamlio import parse_yaml_text

            from campaign.search.targets import TargetPath

            path, text = self.state.inputs["targets"][index]
            self._targets[index] = TargetPath.from_mapping(parse_yaml_text(text, path), source=path,
                                                           name=stem(path), files=self.state.inputs["files"])
        return self._targets[index]

    def config(self):
        """The resolved campaign config stored with the campaign (a dict; empty if none)."""
        return json.loads(self.state.meta.get("config_json") or "{}")

    def weights(self):
        """The campaign's :class:`~campaign.search.objective.ObjectiveWeights`."""
        from campaign.search.objective import ObjectiveWeights

        return ObjectiveWeights.from_mapping(self.config().get("objective"))


def chain_summary(rec, context):
    """One chain's row: identity, progress, best design and its terms, failures.

    Returns
    -------
    dict
        ``id``, ``scene``, ``target``, ``replica``, ``seed`` (the campaign seed;
        the chain's stream is keyed by (seed, id, step)), ``steps``, ``budget``,
        ``done``, ``stop_reason``, ``initial_objective``, ``best_objective``,
        ``best_step``, ``best_epoch``, ``best_wall_time_s``, ``terms``,
        ``volume_fraction``, ``load``, ``n_masks``, ``n_contact_masks``,
        ``n_discs``, ``n_active_discs`` (at full load), ``accepted``,
        ``acceptance_rate``, ``restarts``, ``status_counts``, ``failures``,
        ``detail`` (``current``, ``stale`` or ``missing``), ``path_error``
        (:func:`best_path_error`, None for the synthetic evaluator), ``dropped_discs``
        (discs left out of the analysis at rest, numbered with the scene's obstacles
        first; :func:`analysed_best`), ``fabrication`` (:func:`best_fabrication`), ``verification``
        (:func:`verification_summary`).
    """
    h = rec.history
    best = rec.best or {}
    steps = rec.steps
    counts = dict(sorted(Counter(str(s) for s in h.get("status", ())).items()))
    best_step = int(best.get("step", -1))
    row = _history_row(h, best_step)
    detail_state = detail_status(rec)
    discs, active = _disc_counts(rec, detail_state, context)
    dropped = analysed_best(rec, context)[1] if rec.best else ()
    masks = np.asarray(best.get("masks", np.zeros((0, 5))), dtype=float).reshape(-1, 5)
    accepted = sum(bool(a) for a in h.get("accepted", ()))
    epochs = h.get("epoch", ())
    return {
        "id": rec.chain_id,
        "scene": stem(context.scene_paths[rec.scene]),
        "target": stem(context.target_paths[rec.target]),
        "scene_index": rec.scene,
        "target_index": rec.target,
        "replica": rec.replica,
        "seed": context.state.meta.get("campaign_seed"),
        "steps": steps,
        "budget": rec.budget,
        "done": rec.done,
        "stop_reason": rec.stop_reason,
        "initial_objective": float(h["objective"][0]) if steps else math.nan,
        "best_objective": float(best.get("objective", math.nan)),
        "best_step": best_step,
        "best_epoch": int(h["epoch"][row]) if row is not None else -1,
        "best_wall_time_s": float(h["wall_time"][row]) if row is not None and "wall_time" in h else math.nan,
        "terms": {k: float(v) for k, v in (best.get("terms") or {}).items()},
        "volume_fraction": volume_fraction(rec, context) if rec.best else math.nan,
        "load": float(best.get("load", math.nan)),
        "n_masks": len(masks),
        "n_contact_masks": int(np.count_nonzero(masks[:, 3] >= 0.5)),
        "n_discs": discs,
        "n_active_discs": active,
        "dropped_discs": [int(i) + len(context.scene(rec.scene).obstacle_array) for i in dropped],
        "accepted": accepted,
        "acceptance_rate": accepted / steps if steps else math.nan,
        "restarts": int(max(epochs)) if len(epochs) else 0,
        "status_counts": counts,
        "failures": sum(v for k, v in counts.items() if k != OK),
        "detail": detail_state,
        "path_error": best_path_error(rec, context) if rec.best and context.evaluator != "synthetic" else None,
        "verification": verification_summary(rec, context),
        "fabrication": best_fabrication(rec, context),
        **self_contact_summary(rec.detail if detail_state == "current" else None),
    }


def best_fabrication(rec, context):
    """The fabrication check of a chain's best design as analysed (:mod:`campaign.report.fabrication`).

    Pieces that the mechanism touches are known from the stored re-analysis (self-contact
    per level); without a current one they are ``unknown``. Discs are those of
    :func:`shown_discs`; the process minimum is ``context.min_feature``.

    Returns
    -------
    dict or None
        :meth:`FabricationCheck.as_dict`; None for the synthetic evaluator, a chain without
        a best design or a design without material.
    """
    if rec.best is None or context.evaluator == "synthetic":
        return None
    check = fabrication_of(rec, context)
    return check.as_dict() if check is not None else None


def fabrication_of(rec, context):
    """The :class:`~campaign.report.fabrication.FabricationCheck` of a chain's best design (None without material)."""
    from campaign.report.fabrication import fabrication_check

    nodes, cells = best_mesh(rec, context)
    if nodes is None or len(cells) == 0:
        return None
    scene = context.scene(rec.scene)
    touching, approach = None, (None, None)
    if detail_status(rec) == "current":
        own = rec.detail.get("self_contact_active") if hasattr(rec.detail, "get") else None
        touching = np.zeros((1, len(nodes)), dtype=bool) if own is None else np.asarray(own, dtype=bool)
        approach = _closest_approaches(rec.detail)
    if scene.effects.self_contact == "off":  # members may pass through each other unseen
        touching = None
    return fabrication_check(nodes, cells, _supported(nodes, scene), _node_at(nodes, scene.mesh.nodes[scene.input_node]),
                             shown_discs(rec, context), touching, context.min_feature, *approach)


def _closest_approaches(detail):
    """(member-member, member-disc) closest approach of touching pairs over the levels (mm).

    Minus the largest stored penetration at a level where something touches; None
    where nothing ever touches or the detail does not hold it.
    """
    def approach(active_key, penetration_key):
        if not (hasattr(detail, "get") and active_key in detail and penetration_key in detail):
            return None
        factors = len(np.asarray(detail["load_factors"]))
        active = np.asarray(detail[active_key], dtype=bool).reshape(factors, -1).any(axis=1)
        penetration = np.asarray(detail[penetration_key], dtype=float).reshape(-1)
        return -float(penetration[active].max()) if active.any() and len(penetration) == factors else None

    return (approach("self_contact_active", "self_contact_max_penetration"),
            approach("contact_active", "contact_max_penetration"))


def best_path_error(rec, context):
    """The designer's path error of a chain's best design (:func:`~campaign.search.path_error.path_error`).

    The target is anchored at the best path's first point (the undeformed port). Contact
    onsets (the first level each disc, or self-contact, touches) come from the stored
    detail when it is current; otherwise they are unknown (``contact_onset`` None).

    Returns
    -------
    dict or None
        :meth:`PathError.as_dict` plus ``meets`` (:meth:`PathError.meets`); None without
        a best path.
    """
    from campaign.search.path_error import path_error

    best = rec.best or {}
    path = np.asarray(best.get("path", np.zeros((0, 2))), dtype=float).reshape(-1, 2)
    if len(path) == 0 or not np.all(np.isfinite(path)):
        return None
    onsets = None
    if detail_status(rec) == "current":
        factors = np.asarray(rec.detail["load_factors"], dtype=float)
        if len(factors) == len(path):
            onsets = onset_levels(rec.detail)
    err = path_error(path, context.target(rec.target), onset_levels=onsets)
    out = err.as_dict()
    out["meets"] = err.meets()
    return out


def verification_summary(rec, context):
    """The best design at the verification fidelity beside the search's own analysis.

    The campaign analyses every finished chain's best design once more with
    ``fidelity.subcell`` = ``evaluation.verify_subcell`` (quadratic triangles within 2 % of
    the converged continuum, docs/accuracy.md); this is what a fabricated part does.

    Returns
    -------
    dict or None
        None without a verification. Else ``subcell``, ``status``, ``message``, ``current``
        (it is of the current best design), ``objective`` (search) and ``objective_verified``,
        ``path_error`` (as :func:`best_path_error`, on the verified path; None if it failed),
        ``search_gap`` (largest distance between the search and the verified path, mm) and
        ``search_gap_rel`` (over the target length), ``onset`` and ``onset_verified`` (load
        fraction of the first contact, None: none or unknown), ``cpu_s``.
    """
    from campaign.search.path_error import curve_gap, path_error

    v, best = rec.verified, rec.best
    if v is None or best is None or context.evaluator == "synthetic":
        return None
    out = {"subcell": int(v.get("subcell", 0)), "status": str(v.get("status", "")), "message": str(v.get("message", "")),
           "current": int(v.get("step", -1)) == int(best.get("step", -2)),
           "objective": float(best.get("objective", math.nan)), "objective_verified": math.nan,
           "path_error": None, "search_gap": math.nan, "search_gap_rel": math.nan,
           "onset": _search_onset(rec), "onset_verified": None, "cpu_s": float(v.get("cpu_s", math.nan))}
    path = np.asarray(v.get("path", np.zeros((0, 2))), dtype=float).reshape(-1, 2)
    if out["status"] != OK or len(path) < 2 or not np.all(np.isfinite(path)):
        return out
    factors = np.asarray(v.get("load_factors", np.zeros(0)), dtype=float)
    onset = float(v.get("onset", math.nan))
    onsets = [int(np.argmin(np.abs(factors - onset)))] if math.isfinite(onset) and len(factors) else []
    target = context.target(rec.target)
    err = path_error(path, target, onset_levels=onsets)
    search = np.asarray(best.get("path", np.zeros((0, 2))), dtype=float).reshape(-1, 2)
    gap = curve_gap(search, path) if len(search) else math.nan
    out.update(objective_verified=float(v.get("objective", math.nan)),
               path_error={**err.as_dict(), "meets": err.meets()}, search_gap=gap,
               search_gap_rel=gap / err.target_length if err.target_length > 0 else math.nan,
               onset_verified=onset if math.isfinite(onset) else None)
    return out


def _search_onset(rec):
    """Load fraction of the first contact of the best design at the search fidelity (None: none or unknown)."""
    if detail_status(rec) != "current":
        return None
    levels = onset_levels(rec.detail)
    factors = np.asarray(rec.detail["load_factors"], dtype=float)
    return float(factors[levels[0]]) if levels else None


def onset_levels(detail):
    """Levels where a contact starts: each disc's first touch and, when the detail records
    self-contact (``self_contact_active``, one flag per level), its first touch."""
    levels = [e["level"] for e in contact_events(detail)]
    own = detail.get("self_contact_active") if hasattr(detail, "get") else None
    if own is not None and len(np.asarray(detail["load_factors"])):
        flags = np.asarray(own, dtype=bool).reshape(len(np.asarray(detail["load_factors"])), -1).any(axis=1)
        starts = np.flatnonzero(flags & ~np.concatenate([[False], flags[:-1]]))
        levels += [int(i) for i in starts]
    return sorted(set(levels))


def _history_row(h, step):
    """Index of ``step`` in a chain history, or None."""
    for i, s in enumerate(h.get("step", ())):
        if int(s) == step:
            return i
    return None


def detail_status(rec):
    """``current`` if the stored detail is that of the best design, ``stale`` or ``missing``.

    The detail (mesh, displacements, contact) is computed once a chain is
    done, so an unfinished chain normally has none.
    """
    if rec.detail is None or rec.best is None:
        return "missing"
    return "current" if int(rec.detail.get("step", -2)) == int(rec.best["step"]) else "stale"


def _disc_counts(rec, detail_state, context):
    """(discs, discs active at full load) of the best design; (-1, -1) without a detail.

    Counted are the discs the analysis had: of radius > 0, those left out at rest
    (:func:`analysed_best`) not included.
    """
    if detail_state != "current":
        return -1, -1
    active = np.asarray(rec.detail["contact_active"], dtype=bool)
    n = int(np.count_nonzero(shown_discs(rec, context)[:, 2] > 0))
    return n, int(np.count_nonzero(active[-1])) if len(active) else 0


def analysed_best(rec, context):
    """A chain's best design as its analysis simulated it, and the discs left out.

    Returns
    -------
    design : solver.Design
        The best design with every disc that the analysis left out at rest
        (``evaluation.rest_overlap: drop``) at f = 0
        (:func:`solver.contact.discs.analysed_design`): the design to show, export and build.
    dropped : ndarray of int
        Indices into the design's discs (scene obstacles not counted) of those left out.
    """
    from solver import Design

    design = Design(rec.best["masks"], rec.best["load"])
    if context.evaluator == "synthetic":
        return design, np.zeros(0, dtype=np.int64)
    if rec.chain_id not in context.analysed:
        from solver.contact.discs import analysed_design

        context.analysed[rec.chain_id] = analysed_design(context.scene(rec.scene), design)
    return context.analysed[rec.chain_id]


def shown_discs(rec, context):
    """Scene obstacles, then the discs of :func:`analysed_best`: x, y, radius (mm), shape (k, 3)."""
    return np.vstack([context.scene(rec.scene).obstacle_array, analysed_best(rec, context)[0].discs])


def volume_fraction(rec, context):
    """Volume fraction of a chain's best design (-), as the evaluator saw it.

    Real evaluator: summed smoothed cell area over the region area, from the
    stored detail mesh, or from the continuum rebuilt from the masks when the
    detail is missing (the same numbers; no FE work). Synthetic evaluator:
    its own volume formula. NaN if the design has no continuum.
    """
    masks = np.asarray(rec.best["masks"], dtype=float).reshape(-1, 5)
    if context.evaluator == "synthetic":
        from campaign.service.evaluator import synthetic_volume

        return synthetic_volume(masks)
    nodes, cells = best_mesh(rec, context)
    if nodes is None:
        return math.nan
    from solver.geometry.continuum import cell_areas

    return float(cell_areas(nodes, cells).sum()) / context.scene(rec.scene).mesh.region_area


def best_mesh(rec, context):
    """Smoothed reference nodes (p, 2) and cells (c, 6) of a chain's best design.

    From the stored detail when it is current, else rebuilt from the masks
    with the solver's own masking and smoothing. ``(None, None)`` when the
    design has no continuum.
    """
    if detail_status(rec) == "current" and context.evaluator != "synthetic":
        return np.asarray(rec.detail["nodes"], dtype=float), np.asarray(rec.detail["cells"], dtype=np.int64)
    from solver.geometry.continuum import build_continuum

    continuum, _ = build_continuum(context.scene(rec.scene), np.asarray(rec.best["masks"], dtype=float))
    if continuum is None:
        return None, None
    return continuum.nodes, continuum.cells


def chain_details(state, chain_id, store_path=None, min_feature=None):
    """Everything about one chain for ``report --chain``: the summary row and more.

    Returns
    -------
    dict
        :func:`chain_summary` keys plus ``terms_share`` (fraction of the best
        objective per term), ``improvement`` (initial - best), ``path``
        (start, end displacement and length of the best path, mm),
        ``target_length`` (mm), ``contact_events`` (per disc the first level
        where it touches), ``max_penetration`` (mm), ``failure_messages``
        (most common message per status), ``accepted_steps``, ``migrations``
        (portfolio checkpoints where the chain continued from another chain's best),
        ``lineage`` and ``family`` (:func:`best_lineages`).
    """
    rec = find_chain(state, chain_id)
    context = ChainContext(state, min_feature)
    out = chain_summary(rec, context)
    best = rec.best or {}
    total = out["best_objective"]
    out["terms_share"] = {k: v / total for k, v in out["terms"].items()
                          if k in TERMS and _finite(total) and total > 0}
    out["improvement"] = out["initial_objective"] - total
    out["path"] = _path_numbers(best.get("path"))
    out["target_length"] = context.target(rec.target).length
    out["contact_events"] = contact_events(rec.detail) if out["detail"] == "current" else []
    pen = np.asarray(rec.detail["contact_max_penetration"], dtype=float) if out["detail"] == "current" else []
    out["max_penetration"] = float(np.max(pen)) if len(pen) else math.nan
    out.update(self_contact_summary(rec.detail if out["detail"] == "current" else None))
    out["failure_messages"] = failure_messages(state, rec.chain_id)
    out["migrations"] = [{"checkpoint": int(c), "donor": int(d)} for c, d in _migrations(rec)]
    out["lineage"] = best_lineages(state.chains)[[c.chain_id for c in state.chains].index(rec.chain_id)]
    out["family"] = out["lineage"][-1]["chain"]
    out["accepted_steps"] = [{"step": a["step"], "objective": a["objective"], "load": a["load"]}
                             for a in rec.accepted]
    return out


def self_contact_summary(detail):
    """Whether the best design touches and whether it crosses itself, from its detail.

    Returns
    -------
    dict
        ``touches_itself``: load fraction of the first level with self-contact (None if
        never, NaN if the detail does not record it); ``crosses_itself``: load fraction
        of the first level whose boundary crosses itself (same conventions);
        ``self_contact_penetration`` (mm).
    """
    out = {"touches_itself": math.nan, "crosses_itself": math.nan, "self_contact_penetration": math.nan}
    if detail is None or "crossings" not in detail:
        return out
    factors = np.asarray(detail["load_factors"], dtype=float)
    if len(factors) == 0:
        return out
    touching = np.asarray(detail["self_contact_active"], dtype=bool).reshape(len(factors), -1).any(axis=1)
    crossing = np.asarray(detail["crossings"]).reshape(-1) > 0
    out["touches_itself"] = float(factors[np.argmax(touching)]) if touching.any() else None
    out["crosses_itself"] = float(factors[np.argmax(crossing)]) if crossing.any() else None
    pen = np.asarray(detail["self_contact_max_penetration"], dtype=float)
    out["self_contact_penetration"] = float(pen.max()) if len(pen) else 0.0
    return out


def find_chain(state, chain_id):
    """The :class:`~campaign.service.store.ChainRecord` with id ``chain_id``; KeyError if none."""
    for rec in state.chains:
        if rec.chain_id == chain_id:
            return rec
    ids = [r.chain_id for r in state.chains]
    raise KeyError(f"no chain {chain_id} (chains {ids[0]}..{ids[-1]})" if ids else "the store has no chains")


def _path_numbers(path):
    p = np.asarray(path if path is not None else np.zeros((0, 2)), dtype=float).reshape(-1, 2)
    if len(p) == 0:
        return {"points": 0, "start": None, "end_displacement": None, "length": math.nan}
    return {
        "points": len(p),
        "start": p[0].tolist(),
        "end_displacement": (p[-1] - p[0]).tolist(),
        "length": float(np.sum(np.hypot(*np.diff(p, axis=0).T))),
    }


def contact_events(detail):
    """The first level at which each disc touches.

    Parameters
    ----------
    detail : dict
        A chain's ``detail`` group.

    Returns
    -------
    list of dict
        ``{"disc", "level", "load_factor"}`` in order of onset, one per disc that
        ever touches.
    """
    active = np.asarray(detail["contact_active"], dtype=bool)  # (n+1, k)
    factors = np.asarray(detail["load_factors"], dtype=float)
    events = []
    for k in range(active.shape[1] if active.ndim == 2 else 0):
        levels = np.flatnonzero(active[:, k])
        if len(levels):
            events.append({"disc": k, "level": int(levels[0]), "load_factor": float(factors[levels[0]])})
    return sorted(events, key=lambda e: (e["level"], e["disc"]))


def failure_messages(state, chain_id):
    """Per rejection status of a chain's consumed evaluations: count and the most common message."""
    cols = state.evaluations.columns
    by_status = {}
    for c, used, status, message in zip(cols["chain"], cols["used"], cols["status"], cols["message"]):
        if int(c) == chain_id and used and status != OK:
            by_status.setdefault(str(status), Counter())[str(message)] += 1
    return {s: {"count": sum(m.values()), "message": m.most_common(1)[0][0]} for s, m in sorted(by_status.items())}


# -- series for figures -------------------------------------------------------
def history_series(rec, column):
    """A history column as a float array, +-inf turned into NaN (for plotting); all NaN if absent."""
    if column not in rec.history:
        return np.full(rec.steps, np.nan)
    values = np.asarray(rec.history[column], dtype=float)
    return np.where(np.isfinite(values), values, np.nan)


def term_names(state):
    """Objective terms recorded in the store (the solver's five, or the synthetic evaluator's)."""
    names = []
    for rec in state.chains:
        for k in (rec.best or {}).get("terms") or {}:
            if k != "total" and k not in names:
                names.append(k)
    return names or list(TERMS)


def dominant_term(state):
    """The term with the largest summed value over the chains' best designs."""
    share = Counter({k: 0.0 for k in term_names(state)})
    for rec in state.chains:
        for k, v in ((rec.best or {}).get("terms") or {}).items():
            if k in share and _finite(v):
                share[k] += float(v)
    return share.most_common(1)[0][0]


#: Statuses that are not failed analyses: a result, or a rejection before any FE work.
NOT_FAILED = (OK, INFEASIBLE)


def evaluation_time(cols, consumed_counts):
    """Where the evaluation time went, by status (the measure of docs/performance.md).

    Parameters
    ----------
    cols : dict of sequence
        The evaluation log's columns (``status``, ``t_start``, ``t_end``: s).
    consumed_counts : dict
        Consumed steps by status (:func:`consumed_status_counts`).

    Returns
    -------
    dict
        ``evaluation_time_s`` (the summed time of every evaluation, s),
        ``time_share_by_status`` (fraction of it per status), ``failed_time_share``
        (statuses other than converged and infeasible: analyses that failed) and
        ``infeasible_step_share`` (infeasible steps over consumed steps).
    """
    spent = np.asarray(cols["t_end"], dtype=float) - np.asarray(cols["t_start"], dtype=float)
    spent = np.where(np.isfinite(spent) & (spent > 0.0), spent, 0.0)
    total = float(spent.sum())
    by_status = Counter()
    for status, seconds in zip(cols["status"], spent):
        by_status[str(status)] += float(seconds)
    shares = {k: v / total if total > 0 else 0.0 for k, v in sorted(by_status.items())}
    steps = sum(consumed_counts.values())
    return {
        "evaluation_time_s": total,
        "time_share_by_status": shares,
        "failed_time_share": sum(v for k, v in shares.items() if k not in NOT_FAILED),
        "infeasible_step_share": consumed_counts.get(INFEASIBLE, 0) / steps if steps else 0.0,
    }


#: Path errors (H/L) whose first reaching :func:`time_to_path_error` measures.
TIME_TO = (0.15, 0.10)


def best_path_error_curve(rec, context, cols):
    """The path error of a chain's best design against the evaluation seconds spent.

    The chain's accepted designs in step order; each one that improves the best is
    measured (:func:`campaign.search.path_error.path_error`, without contact onsets); the
    time is the summed ``t_end - t_start`` of the chain's evaluations up to its step
    (speculative and retried ones included: they are what it cost).

    Returns
    -------
    list of dict
        One per improvement: ``step``, ``seconds``, ``hausdorff_rel`` and ``turn_error``
        (largest |turn error| over the target's kinks, deg; NaN where not measurable,
        0 for a target without kinks).
    """
    from campaign.search.path_error import path_error

    target = context.target(rec.target)
    chain = np.asarray(cols["chain"], dtype=int)
    step = np.asarray(cols["step"], dtype=int)
    spent = np.asarray(cols["t_end"], dtype=float) - np.asarray(cols["t_start"], dtype=float)
    spent = np.where((chain == rec.chain_id) & np.isfinite(spent) & (spent > 0), spent, 0.0)
    out, best = [], math.inf
    for entry in sorted(rec.accepted, key=lambda a: a["step"]):
        if not entry["objective"] < best or len(entry["path"]) < 2:
            continue
        best = entry["objective"]
        err = path_error(np.asarray(entry["path"], dtype=float), target)
        turns = [abs(k.turn_error) for k in err.kinks]
        out.append({"step": int(entry["step"]), "seconds": float(spent[step <= entry["step"]].sum()),
                    "hausdorff_rel": err.hausdorff_rel, "turn_error": max(turns) if turns else 0.0})
    return out


def time_to_path_error(rec, context, cols, thresholds=TIME_TO):
    """Evaluation seconds a chain spent until its best design first reached each path error
    (H/L, :func:`best_path_error_curve`).

    Returns
    -------
    dict
        Threshold (as text, e.g. ``"0.15"``) -> seconds, or None when never reached.
    """
    curve = best_path_error_curve(rec, context, cols)
    return {f"{t:.2f}": next((p["seconds"] for p in curve if p["hausdorff_rel"] <= t), None) for t in thresholds}


def time_to_text(chains):
    """One line: median time to each path error over the chains that reached it."""
    rows = [c["time_to_path_error"] for c in chains if c.get("time_to_path_error")]
    if not rows:
        return ""
    parts = []
    for key in rows[0]:
        seconds = [r[key] for r in rows if r[key] is not None]
        median = f"median {float(np.median(seconds)):.0f} s" if seconds else "-"
        parts.append(f"H/L <= {key}: {median} ({len(seconds)}/{len(rows)} chains)")
    return "time to a good design (evaluation seconds of a chain until its best first reached it): " + "; ".join(parts)


def clock_verdicts_text(found):
    """The clock verdicts a store consumed, in words, from its meta or its summary: the first
    three named, the rest counted (older stores name none: a timeout or a hung evaluation)."""
    named = list(found.get("wall_clock_verdicts", []))
    if not named:
        return "a timeout or a hung evaluation"
    total = max(int(found.get("wall_clock_verdict_count", 0)), len(named))
    return "; ".join(named[:3]) + (f"; and {total - 3} more" if total > 3 else "")


def evaluation_time_text(summary):
    """One line of :func:`evaluation_time` from a :func:`campaign_summary`."""
    shares = summary["time_share_by_status"]
    failed = ", ".join(f"{k} {100 * v:.1f} %" for k, v in sorted(shares.items(), key=lambda kv: -kv[1])
                       if k not in NOT_FAILED)
    return (f"evaluation time {summary['evaluation_time_s']:.0f} s: converged {100 * shares.get(OK, 0.0):.1f} %, "
            f"failed analyses {100 * summary['failed_time_share']:.1f} %" + (f" ({failed})" if failed else "")
            + f", infeasible {100 * shares.get(INFEASIBLE, 0.0):.1f} %; infeasible steps "
            f"{100 * summary['infeasible_step_share']:.1f} % of those consumed")


def consumed_status_counts(state):
    """Counts by status over every consumed step of every chain."""
    counts = Counter()
    for rec in state.chains:
        counts.update(str(s) for s in rec.history.get("status", ()))
    return dict(counts)


@dataclass
class BestView:
    """The best design of a chain, ready to draw (all lengths in mm).

    Attributes
    ----------
    chain_id : int
    nodes : ndarray, shape (p, 2)
        Smoothed reference positions.
    cells : ndarray of int, shape (c, 6)
    displacements : ndarray, shape (n+1, p, 2)
        One per converged level (a single zero level without a detail).
    load_factors : ndarray, shape (n+1,)
    discs : ndarray, shape (k, 3)
        Scene obstacles first, then the design's discs: x, y, radius.
    n_obstacles : int
    active : ndarray of bool, shape (n+1, k)
    path : ndarray, shape (n+1, 2)
        Output-port positions.
    target : ndarray, shape (q, 2)
        The target path placed at the undeformed output port.
    target_kinks : ndarray of int
        Index of the vertex that turns most in each of the target's kinks
        (:func:`~campaign.search.path_error.kink_vertices`).
    contact_events : list of dict
        See :func:`contact_events`.
    input_node, output_node : int
        Local node indices of the ports (-1 when unknown).
    input_direction : ndarray, shape (2,)
    load : float
    fixed : ndarray of bool, shape (p,)
        Supported nodes.
    source : str
        ``detail`` (the stored re-analysis), ``rebuilt`` (mesh rebuilt from
        the masks, no displacements) or ``none`` (no continuum).
    path_error : dict or None
        :func:`best_path_error` of the chain.
    self_touching : ndarray of bool, shape (n+1, p) or None
        Nodes where members touch each other, per level (None when not recorded).
    verified_path : ndarray, shape (m, 2)
        The output port at the verification fidelity (empty without a converged one).
    verification : dict or None
        :func:`verification_summary` of the chain.
    """

    chain_id: int
    nodes: np.ndarray
    cells: np.ndarray
    displacements: np.ndarray
    load_factors: np.ndarray
    discs: np.ndarray
    n_obstacles: int
    active: np.ndarray
    path: np.ndarray
    target: np.ndarray
    target_kinks: np.ndarray
    contact_events: list
    input_node: int
    output_node: int
    input_direction: np.ndarray
    load: float
    fixed: np.ndarray
    source: str
    path_error: dict | None = None
    self_touching: np.ndarray | None = None
    verified_path: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    verification: dict | None = None


def best_view(state, chain_id, context=None):
    """The :class:`BestView` of a chain's best design; None if it has no best design."""
    context = context or ChainContext(state)
    rec = find_chain(state, chain_id)
    if rec.best is None:
        return None
    scene = context.scene(rec.scene)
    best = rec.best
    path = np.asarray(best["path"], dtype=float).reshape(-1, 2)
    target = context.target(rec.target).points
    origin = path[0] if len(path) else scene.mesh.nodes[scene.output_node]
    placed = target - target[0] + origin
    obstacles = len(scene.obstacle_array)
    if detail_status(rec) == "current":
        d = rec.detail
        nodes, cells = np.asarray(d["nodes"], dtype=float), np.asarray(d["cells"], dtype=np.int64)
        disp, factors = np.asarray(d["displacements"], dtype=float), np.asarray(d["load_factors"], dtype=float)
        discs = shown_discs(rec, context)
        active = np.asarray(d["contact_active"], dtype=bool).reshape(len(factors), len(discs))
        events, source = contact_events(d), "detail"
        own = d.get("self_contact_active") if hasattr(d, "get") else None
        self_touching = None
        if own is not None and np.asarray(own).size == len(factors) * len(nodes):
            self_touching = np.asarray(own, dtype=bool).reshape(len(factors), len(nodes))
    else:
        self_touching = None
        nodes, cells = best_mesh(rec, context)
        source = "rebuilt" if nodes is not None else "none"
        if nodes is None:
            nodes, cells = np.zeros((0, 2)), np.zeros((0, 6), dtype=np.int64)
        discs = shown_discs(rec, context)
        disp, factors = np.zeros((1, len(nodes), 2)), np.zeros(1)
        active, events = np.zeros((1, len(discs)), dtype=bool), []
    mesh = scene.mesh
    return BestView(
        chain_id=rec.chain_id, nodes=nodes, cells=cells, displacements=disp, load_factors=factors,
        discs=discs, n_obstacles=min(obstacles, len(discs)), active=active, path=path, target=placed,
        target_kinks=kink_vertices(target), contact_events=events,
        input_node=_node_at(nodes, mesh.nodes[scene.input_node]),
        output_node=_node_at(nodes, mesh.nodes[scene.output_node]),
        input_direction=np.asarray(scene.input_direction, dtype=float),
        load=float(best["load"]), fixed=_supported(nodes, scene), source=source,
        path_error=best_path_error(rec, context) if context.evaluator != "synthetic" else None,
        self_touching=self_touching, **_verified_view(rec, context),
    )


def _verified_view(rec, context):
    """``verified_path`` and ``verification`` of :class:`BestView` (a current, converged verification only)."""
    summary = verification_summary(rec, context)
    if summary is None or not summary["current"] or summary["path_error"] is None:
        return {"verification": summary}
    return {"verification": summary,
            "verified_path": np.asarray(rec.verified["path"], dtype=float).reshape(-1, 2)}


def _node_at(nodes, point, tol=1e-9):
    """Local index of the node at ``point`` (ports never move in smoothing); -1 if none."""
    if len(nodes) == 0:
        return -1
    d = np.hypot(*(nodes - np.asarray(point)).T)
    i = int(np.argmin(d))
    return i if d[i] <= tol * (1.0 + float(np.abs(point).max())) else -1


def _supported(nodes, scene):
    fixed = np.zeros(len(nodes), dtype=bool)
    for s in scene.supports:
        x0, y0, x1, y1 = s.box
        fixed |= (nodes[:, 0] >= x0) & (nodes[:, 0] <= x1) & (nodes[:, 1] >= y0) & (nodes[:, 1] <= y1)
    return fixed


def stage_levels(view, count=4):
    """Levels to show as intermediate configurations.

    The levels nearest to load fractions 1/count, 2/count, ..., 1, and the level
    of every contact onset, sorted and without repeats (at most ``count + 3``).
    """
    factors = np.asarray(view.load_factors, dtype=float)
    if len(factors) < 2:
        return [0] * (len(factors) > 0)
    picks = {int(np.argmin(np.abs(factors - k / count))) for k in range(1, count + 1)}
    picks |= {e["level"] for e in view.contact_events[:3]}
    picks.discard(0)
    return sorted(picks)


# -- helpers ----------------------------------------------------------------
def stem(path):
    """File name without directory and extension."""
    return os.path.splitext(os.path.basename(path))[0]


def _finite(x):
    return isinstance(x, (int, float, np.floating, np.integer)) and math.isfinite(float(x))


def jsonable(obj):
    """``obj`` with numpy values made plain and non-finite floats made None (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    return obj


# -- re-check of a stored path ----------------------------------------------------
def stored_load_factors(rec, load_steps):
    """Load factors of a chain's stored best path, or None when they cannot be known.

    From the detail when it is current; otherwise the nominal levels k/n if
    the path has n + 1 points (no cut-back inserted a level); else None.
    """
    n_points = len(np.asarray(rec.best["path"]).reshape(-1, 2))
    if detail_status(rec) == "current":
        factors = np.asarray(rec.detail["load_factors"], dtype=float)
        if len(factors) == n_points:
            return factors
    if n_points == load_steps + 1:
        return np.arange(load_steps + 1) / load_steps
    return None


def path_deviation(ref_path, ref_factors, path, factors):
    """How far a path moved from a reference path, level by level (mm).

    Both paths are piecewise linear in the load factor; the new one is
    interpolated at the reference's load factors (up to the load both reached).
    When the reference's factors are unknown (None), both paths are compared at
    64 points equally spaced in normalised arc length instead.

    Returns
    -------
    dict
        ``max``, ``rms`` and ``end`` distance (mm), ``reference_length`` (mm),
        ``relative_max`` (max over the reference length), ``levels`` compared,
        ``load_reached`` by both, and ``by`` (``load_factor`` or ``arc_length``).
    """
    ref = np.asarray(ref_path, dtype=float).reshape(-1, 2)
    new = np.asarray(path, dtype=float).reshape(-1, 2)
    length = float(np.sum(np.hypot(*np.diff(ref, axis=0).T))) if len(ref) > 1 else 0.0
    if len(ref) == 0 or len(new) == 0:
        return {"max": math.nan, "rms": math.nan, "end": math.nan, "reference_length": length,
                "relative_max": math.nan, "levels": 0, "load_reached": 0.0, "by": "none"}
    if ref_factors is not None:
        f_ref = np.asarray(ref_factors, dtype=float)
        f_new = np.asarray(factors, dtype=float)
        reach = min(f_ref[-1], f_new[-1])
        keep = f_ref <= reach + 1e-12
        at = f_ref[keep]
        a = ref[keep]
        b = np.column_stack([np.interp(at, f_new, new[:, 0]), np.interp(at, f_new, new[:, 1])])
        by = "load_factor"
    else:
        from campaign.search.objective import clean_path, resample_by_arc_length

        a, b = (resample_by_arc_length(clean_path(p), 64) if len(clean_path(p)) > 1 else p[:1]
                for p in (ref, new))
        reach, by = 1.0, "arc_length"
    d = np.hypot(*(a - b).T) if len(a) == len(b) else np.array([math.inf])
    return {
        "max": float(d.max()), "rms": float(np.sqrt(np.mean(d**2))), "end": float(d[-1]),
        "reference_length": length, "relative_max": float(d.max()) / length if length > 0 else math.nan,
        "levels": int(len(d)), "load_reached": float(reach), "by": by,
    }
