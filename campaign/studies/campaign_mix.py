"""The campaign mix: the designs a real chain evaluates, replayed and timed.

A chain's candidates are a pure function of the campaign seed, the chain id, the
step and the outcomes told back (accepted or not). :func:`replay` therefore rebuilds
every candidate of every chain from the chain histories of a finished campaign (a
store) without solving anything, and checks itself against the accepted designs the
store kept. :func:`time_mix` analyses a mix one design at a time and records, per
design, the status, wall and CPU time, the phases and the counted work;
:func:`summarize` turns those rows into the benchmark's tables. :func:`time_self_contact`
analyses every design with ``effects.self_contact`` auto and off side by side, and
:func:`summarize_self_contact` gives the cost of self-contact on the mix.

A mix is saved as JSON (floats round-trip exactly), so that two builds of the solver
can be timed on the same designs (``benchmarks/bench_release_mix.py``).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from solver import Design, Scene, analyze
from solver.inputs.yamlio import parse_yaml_text

from campaign.search.chain import Evaluation, HillClimberChain

#: Statuses counted as failed analyses (FE work done, no path).
FAILED = ("not_converged", "contact_chattering", "contact_not_converged", "inverted_element",
          "singular_system", "non_finite", "timeout", "internal_error")
#: Steps of one of the paper's chains (Kumar, Sauer and Saxena 2016).
PAPER_CHAIN_STEPS = 40_000
#: Mix file format tag.
MIX_FORMAT = "ccm-campaign-mix-1"


@dataclass(frozen=True)
class MixDesign:
    """One evaluated candidate: which chain and step, its scene, the design and its recorded status."""

    chain: int
    step: int
    scene: int
    design: Design
    status: str


@dataclass(frozen=True)
class Mix:
    """Designs of a campaign with the scene texts they are analysed in."""

    scenes: list  # of (source, YAML text)
    designs: list  # of MixDesign
    #: Scene settings the campaign overrides in every analysis (``evaluation.rest_overlap``),
    #: as ``Scene.with_changes`` sections, e.g. ``{"contact": {"rest_overlap": "drop"}}``.
    overrides: dict = field(default_factory=dict)

    def scene_objects(self):
        scenes = [Scene.from_mapping(parse_yaml_text(text, source), source=source) for source, text in self.scenes]
        return [scene.with_changes(**self.overrides) for scene in scenes]

    def with_designs(self, designs):
        """The same scenes and overrides with other designs."""
        return replace(self, designs=list(designs))

    def analysed(self, failed=False, converged_every=None):
        """Designs the solver analyses (not ``infeasible``): only those recorded as
        failed, every ``converged_every``-th converged one, or all of them."""
        if failed:
            return [d for d in self.designs if d.status in FAILED]
        if converged_every:
            return [d for d in self.designs if d.status == "converged"][::converged_every]
        return [d for d in self.designs if d.status != "infeasible"]

    def subset(self, count):
        """At most ``count`` designs, evenly spaced over the mix (keeps the order)."""
        if count is None or count >= len(self.designs):
            return self
        index = np.unique(np.linspace(0, len(self.designs) - 1, count).round().astype(int))
        return self.with_designs(self.designs[i] for i in index)

    def save(self, path):
        rows = [{"chain": d.chain, "step": d.step, "scene": d.scene, "status": d.status,
                 "load": float(d.design.load), "masks": np.asarray(d.design.masks, float).tolist()}
                for d in self.designs]
        with open(path, "w", encoding="utf-8") as fh:
            json.dump({"format": MIX_FORMAT, "scenes": [list(s) for s in self.scenes], "designs": rows,
                       "overrides": self.overrides}, fh)

    @classmethod
    def load(cls, path):
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
        if data.get("format") != MIX_FORMAT:
            raise ValueError(f"{path}: not a campaign mix file (format {data.get('format')!r})")
        designs = [MixDesign(r["chain"], r["step"], r["scene"],
                             Design(np.asarray(r["masks"], float).reshape(-1, 5), float(r["load"])), r["status"])
                   for r in data["designs"]]
        return cls([tuple(s) for s in data["scenes"]], designs, data.get("overrides", {}))


def replay(config, histories):
    """Every candidate the chains of ``config`` evaluated, rebuilt from their histories.

    Parameters
    ----------
    config : campaign.service.config.CampaignConfig
    histories : list of dict
        Per chain (in chain-id order): ``status`` and ``objective`` per consumed
        step, ``accepted``: the accepted designs as (step, masks, load), and
        optionally ``migrations``: the portfolio's (checkpoint, donor chain) pairs.

    Returns
    -------
    Mix

    Raises
    ------
    ValueError
        If a rebuilt accepted design differs from the recorded one (the store was
        written by an incompatible chain or mutation).
    """
    from campaign.search.portfolio import Migration
    from campaign.service.config import chain_settings

    settings = chain_settings(config)
    scene_paths = config.data["chains"]["scenes"]
    specs = list(config.chain_specs())
    chains, done, designs = {}, {}, {}
    for spec in specs:
        chain = HillClimberChain(spec.chain_id, config.seed, settings.spaces[spec.scene], settings.mutation,
                                 settings.initial[spec.scene], settings.stopping, settings.restart)
        chain.stopping = None  # the recorded history decides how far to go
        chains[spec.chain_id], done[spec.chain_id], designs[spec.chain_id] = chain, 0, []
    # The portfolio moves a chain to another's best design once both consumed `checkpoint`
    # steps: replay every chain to each checkpoint in turn, then apply what was recorded.
    moves = sorted((int(c), i, int(donor)) for i, h in enumerate(histories)
                   for c, donor in h.get("migrations", []))
    checkpoints = sorted({c for c, _, _ in moves}) + [math.inf]
    for checkpoint in checkpoints:
        for spec, history in zip(specs, histories):
            done[spec.chain_id] = _replay_until(spec, chains[spec.chain_id], history, done[spec.chain_id],
                                                checkpoint, designs[spec.chain_id])
        for c, i, donor in moves:
            if c == checkpoint:
                source = chains[donor]
                chains[specs[i].chain_id].adopt(source.best_design, source.best_objective, source.best_terms,
                                                Migration(specs[i].chain_id, donor, c, source.best_objective))
    scenes = [(p, config.files[p]) for p in scene_paths]
    mode = (config.data.get("evaluation") or {}).get("rest_overlap", "scene")
    overrides = {} if mode in (None, "scene") else {"contact": {"rest_overlap": mode}}
    return Mix(scenes, [d for spec in specs for d in designs[spec.chain_id]], overrides)


def _replay_until(spec, chain, history, start, checkpoint, out):
    """Replay recorded steps ``start``... of one chain until it consumed ``checkpoint`` steps;
    appends the candidates to ``out`` and returns the index of the next recorded step."""
    recorded = {int(step): (masks, load) for step, masks, load in history["accepted"]}
    outcomes = list(zip(history["status"], history["objective"]))
    index = start
    while index < len(outcomes) and index < checkpoint:
        status, objective = outcomes[index]
        (cand,) = chain.propose(1)
        out.append(MixDesign(spec.chain_id, cand.step, spec.scene, cand.design, str(status)))
        value = None if objective is None or not math.isfinite(objective) else float(objective)
        chain.tell([Evaluation(spec.chain_id, cand.step, str(status), value, None, {}, cand.parent)])
        if cand.step in recorded:
            masks, load = recorded[cand.step]
            if not (np.array_equal(np.asarray(masks).reshape(-1, 5), cand.design.masks)
                    and float(load) == float(cand.design.load)):
                raise ValueError(f"chain {spec.chain_id} step {cand.step}: the replayed design differs "
                                 "from the accepted one in the store")
        index += 1
    return index


def analyse_one(scene, design):
    """Analyse one design; a row of wall and CPU time, phases and counted work."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = analyze(scene, design)
    cpu = time.process_time() - cpu
    wall = time.perf_counter() - wall
    active = bool(result.contact) and bool(np.any([level.active.any() for level in result.contact]))
    return {
        "status": result.status.value, "wall_s": wall, "cpu_s": cpu,
        "phases": {k: float(v) for k, v in result.timings.items()},
        "newton_iterations": int(result.newton_iterations), "factorizations": int(result.factorizations),
        "work": dict(getattr(result, "work", {}) or {}),
        "contact_active": active, "path": np.asarray(result.path, float),
    }


def time_mix(mix, twins=False):
    """Analyse every design of ``mix``; one row per design (see :func:`analyse_one`).

    With ``twins`` every design whose contact became active is analysed again with
    contact off, and its row gains ``twin_wall_s`` and ``twin_cpu_s``.
    """
    scenes = mix.scene_objects()
    free = [s.with_changes(effects={"contact": "off"}) for s in scenes]
    rows = []
    for d in mix.designs:
        row = analyse_one(scenes[d.scene], d.design)
        row.update(chain=d.chain, step=d.step, recorded_status=d.status)
        if twins and row["contact_active"]:
            twin = analyse_one(free[d.scene], d.design)
            row.update(twin_wall_s=twin["wall_s"], twin_cpu_s=twin["cpu_s"], twin_status=twin["status"])
        rows.append(row)
    return rows


def time_self_contact(mix, repeats=1):
    """Every design of ``mix`` analysed with ``effects.self_contact`` auto and off, alternating.

    The two analyses of a design run back to back (which one goes first alternates from
    design to design, and with ``repeats`` > 1 the faster of the repeats is kept), so a
    changing machine load affects both alike.

    Returns
    -------
    list of dict
        Per design: ``auto`` and ``off`` rows of :func:`analyse_one`, plus whether the
        term was built (``built``), the design touched itself with auto (``touches``) and
        crossed itself with off (``crosses_off``).
    """
    scenes = mix.scene_objects()
    switched = [{mode: s.with_changes(effects={"self_contact": mode}) for mode in ("auto", "off")} for s in scenes]
    rows = []
    for k, d in enumerate(mix.designs):
        order = ("auto", "off") if k % 2 == 0 else ("off", "auto")
        best, facts = {}, {}
        for _ in range(repeats):
            for mode in order:
                scene = switched[d.scene][mode]
                wall, cpu = time.perf_counter(), time.process_time()
                result = analyze(scene, d.design)
                cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
                if mode not in best or cpu < best[mode]["cpu_s"]:
                    best[mode] = {"status": result.status.value, "cpu_s": cpu, "wall_s": wall,
                                  "newton_iterations": int(result.newton_iterations)}
                if mode == "auto":
                    facts.update(built=bool(result.effects.get("self_contact")),
                                 touches=result.touches_itself is not None)
                else:
                    facts.update(crosses_off=bool(result.crosses_itself))
        rows.append({"chain": d.chain, "step": d.step, "auto": best["auto"], "off": best["off"], **facts})
    return rows


def summarize_self_contact(rows, clock="cpu_s"):
    """Median and p90 time with self-contact auto and off, over the designs that did FE work.

    A design did FE work when its ``off`` analysis was not ``infeasible`` (an infeasible
    design is refused before any solve, the same way under both switches).

    Returns
    -------
    dict
        ``designs``, ``fe_designs``, ``auto`` and ``off`` (n, median, p90, mean, total),
        ``median_ratio`` (auto median / off median), ``p90_ratio``, ``per_design_ratio_median``,
        and counts of designs with the term built, touching themselves (auto) and
        crossing themselves (off).
    """
    fe = [r for r in rows if r["off"]["status"] != "infeasible"]
    auto, off = _stats([r["auto"][clock] for r in fe]), _stats([r["off"][clock] for r in fe])
    ratio = [r["auto"][clock] / r["off"][clock] for r in fe if r["off"][clock] > 0]
    out = {
        "designs": len(rows), "fe_designs": len(fe), "clock": clock, "auto": auto, "off": off,
        "median_ratio": auto["median_s"] / off["median_s"] if fe and off["median_s"] else None,
        "p90_ratio": auto["p90_s"] / off["p90_s"] if fe and off["p90_s"] else None,
        "per_design_ratio_median": float(np.median(ratio)) if ratio else None,
        "built": sum(r["built"] for r in fe), "touching": sum(r["touches"] for r in fe),
        "crossing_off": sum(r["crosses_off"] for r in fe),
    }
    return out


def _stats(values):
    v = np.asarray(values, float)
    if not len(v):
        return {"n": 0, "median_s": None, "p90_s": None, "mean_s": None, "total_s": 0.0}
    return {"n": int(len(v)), "median_s": float(np.median(v)), "p90_s": float(np.percentile(v, 90)),
            "mean_s": float(v.mean()), "total_s": float(v.sum())}


def summarize(rows, clock="cpu_s"):
    """Tables of a timed mix.

    Returns
    -------
    dict
        ``by_status`` (count, median, p90, mean, total and share of the time),
        ``phases_s`` (summed over the mix), ``per_analysis`` (median Newton
        iterations and factorisations of analyses that did FE work), the failed
        share, evaluations per CPU-second, the estimated time of a paper chain and,
        when twins were run, the median contact / contact-free time ratio.
    """
    total = sum(r[clock] for r in rows)
    by_status = {}
    for status in sorted({r["status"] for r in rows}):
        s = _stats([r[clock] for r in rows if r["status"] == status])
        s["share"] = s["total_s"] / total if total > 0 else 0.0
        by_status[status] = s
    phases = {}
    for r in rows:
        for k, v in r["phases"].items():
            phases[k] = phases.get(k, 0.0) + v
    fe = [r for r in rows if r["status"] != "infeasible"]
    work = {}
    for r in fe:
        for k, v in r["work"].items():
            work.setdefault(k, []).append(v)
    failed = sum(r[clock] for r in rows if r["status"] in FAILED)
    per_eval = total / max(len(rows), 1)
    out = {
        "designs": len(rows), "clock": clock, "total_s": total, "by_status": by_status, "phases_s": phases,
        "per_analysis": {
            "newton_iterations_median": float(np.median([r["newton_iterations"] for r in fe])) if fe else 0.0,
            "newton_iterations_mean": float(np.mean([r["newton_iterations"] for r in fe])) if fe else 0.0,
            "factorizations_median": float(np.median([r["factorizations"] for r in fe])) if fe else 0.0,
            "factorizations_mean": float(np.mean([r["factorizations"] for r in fe])) if fe else 0.0,
            **{f"{k}_mean": float(np.mean(v)) for k, v in work.items()},
        },
        "failed_share": failed / total if total > 0 else 0.0,
        "converged_fraction": sum(r["status"] == "converged" for r in rows) / max(len(rows), 1),
        "evaluations_per_cpu_s": len(rows) / total if total > 0 else float("inf"),
        "paper_chain_hours": PAPER_CHAIN_STEPS * per_eval / 3600.0,
    }
    key = "twin_" + clock
    ratios = [r[clock] / r[key] for r in rows if key in r and r[key] > 0 and r["status"] == "converged"
              and r.get("twin_status") == "converged"]
    if ratios:
        out["contact_to_free_ratio_median"] = float(np.median(ratios))
        out["contact_twins"] = len(ratios)
    return out
