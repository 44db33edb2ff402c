"""``ccm-campaign evaluate SCENE.yaml [--design FILE]``: analyse one design.

``--fidelity quadrature=25,load_steps=40`` overrides the scene's fidelity
settings (validated like the scene file). ``--compare-store STORE [--chain ID]``
re-analyses a chain's best design (or ``--design``, in ``SCENE`` or the
scene the campaign used) and reports how far the output path moves from the
stored one and how the objective changes: at the campaign's fidelity the
path is reproduced to round-off; at a higher fidelity the difference is the
user's own accuracy check of a result.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import numpy as np

from solver import Design, InputError, Scene, analyze

from campaign.cli.args import parse


def build_parser():
    parser = argparse.ArgumentParser(prog="ccm-campaign evaluate", description=__doc__)
    parser.add_argument("scene", nargs="?", help="scene YAML file (default with --compare-store: the campaign's)")
    parser.add_argument("--design", help="design YAML file (masks and load); default: no masks, --load")
    parser.add_argument("--load", type=float, default=100.0, help="input load (N) when no design file is given")
    parser.add_argument("--json", action="store_true", help="print machine-readable JSON")
    parser.add_argument("--png", help="draw the undeformed and deformed continuum and the path")
    parser.add_argument("--vtu", metavar="OUT.pvd",
                        help="write the displacement history as a ParaView time series: OUT.pvd and "
                             "OUT/level_NNN.vtu, one per converged load level")
    parser.add_argument("--deadline", type=float, help="wall-clock budget (s)")
    parser.add_argument("--fidelity", metavar="KEY=VALUE,...",
                        help="override fidelity settings, e.g. quadrature=25,load_steps=40")
    parser.add_argument("--compare-store", metavar="STORE",
                        help="compare with the stored best path of a chain of this campaign store")
    parser.add_argument("--chain", type=int, metavar="ID", help="chain for --compare-store (default: the best)")
    return parser


def main(argv=None):
    parser = build_parser()
    args, code = parse(parser, argv)
    if args is None:
        return code
    if args.scene is None and args.compare_store is None:
        print("ccm-campaign evaluate: a scene file is needed (or --compare-store STORE)", file=sys.stderr)
        return 2
    if args.chain is not None and args.compare_store is None:
        print("ccm-campaign evaluate: --chain needs --compare-store STORE", file=sys.stderr)
        return 2
    reference = None
    try:
        if args.compare_store is not None:
            reference = stored_reference(args.compare_store, args.chain)
        overrides = parse_fidelity(args.fidelity)
        scene = _scene(args.scene, reference, overrides)
        if args.design:
            design = Design.from_yaml(args.design)
        elif reference is not None:
            design = reference["design"]
        else:
            design = Design(np.zeros((0, 5)), args.load)
    except InputError as err:
        print(f"ccm-campaign evaluate: {err}", file=sys.stderr)
        return 2
    if not np.isfinite(args.load):
        print("ccm-campaign evaluate: --load: must be a finite number of N", file=sys.stderr)
        return 2
    if args.vtu is not None and not args.vtu.endswith(".pvd"):
        print("ccm-campaign evaluate: --vtu: must name a .pvd file (the ParaView time series)", file=sys.stderr)
        return 2
    if args.deadline is not None and not (args.deadline > 0 and np.isfinite(args.deadline)):
        print("ccm-campaign evaluate: --deadline: must be a positive number of seconds", file=sys.stderr)
        return 2
    result = analyze(scene, design, deadline=args.deadline)
    comparison = compare(result, scene, reference) if reference is not None else None
    if args.json:
        out = result_summary(result)
        if comparison is not None:
            from campaign.report.summary import jsonable

            out["comparison"] = jsonable(comparison)
        print(json.dumps(out, indent=1))
    else:
        _print_text(result)
        if comparison is not None:
            _print_comparison(comparison)
    if args.png:
        from campaign.report.drawing import save_analysis_png

        save_analysis_png(result, args.png)
    if args.vtu and len(result.cells):
        from campaign.report.vtu import write_vtu_series

        write_vtu_series(args.vtu, result.nodes, result.cells, result.displacements, result.load_factors)
    return 0


def result_summary(result):
    """The JSON-ready fields of a result."""
    return {
        "status": result.status.value,
        "reason": result.reason,
        "volume_fraction": None if not np.isfinite(result.volume_fraction) else result.volume_fraction,
        "load_reached": result.load_reached,
        "path": result.path.tolist(),
        "load_factors": result.load_factors.tolist(),
        "newton_iterations": result.newton_iterations,
        "dropped_discs": [int(i) for i in result.dropped_discs],
        "effects": result.effects,
        "timings": result.timings,
        "contact": [
            {"active": lvl.active.tolist(), "force": lvl.force.tolist(),
             "max_penetration": lvl.max_penetration, "stick": lvl.stick.tolist()}
            for lvl in result.contact
        ],
    }


def _print_text(result):
    print(f"status           {result.status.value}" + (f" ({result.reason})" if result.reason else ""))
    print(f"volume fraction  {result.volume_fraction:.4f}")
    print(f"load reached     {result.load_reached:.4f}")
    print(f"newton iters     {result.newton_iterations}")
    if len(result.dropped_discs):
        print(f"discs left out   {', '.join(str(int(i)) for i in result.dropped_discs)} (they meet the material "
              "at rest: contact.rest_overlap drop; set their masks' f to 0 to build what was analysed)")
    print("timings (ms)     " + ", ".join(f"{k} {1e3 * v:.1f}" for k, v in result.timings.items()))
    if len(result.path):
        print("path (mm)        load   x          y")
        for f, (x, y) in zip(result.load_factors, result.path):
            print(f"                 {f:.3f}  {x:10.5f} {y:10.5f}")


# -- re-check against a campaign store -------------------------------------------
def parse_fidelity(text):
    """``"quadrature=25,load_steps=40"`` -> ``{"quadrature": 25, "load_steps": 40}`` (YAML scalars).

    Keys and ranges are checked when the scene is built (``fidelity.KEY`` named).
    """
    import yaml

    if not text:
        return {}
    out = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise InputError("--fidelity", f"expected KEY=VALUE[,KEY=VALUE...], got {item!r}")
        try:
            out[key.strip()] = yaml.safe_load(value.strip())
        except yaml.YAMLError:
            raise InputError("--fidelity", f"{key.strip()}: not a number or boolean: {value.strip()!r}") from None
    return out


def _scene(path, reference, overrides):
    """The scene from ``path`` (else the campaign's), with fidelity overrides, validated."""
    from solver.inputs.yamlio import load_yaml_file, parse_yaml_text

    if path is not None:
        data, source = load_yaml_file(path), path
    else:
        source, text = reference["scene_source"], reference["scene_text"]
        data = parse_yaml_text(text, source)
    if overrides:
        if not isinstance(data, dict):
            raise InputError("scene", "must be a mapping", source)
        fidelity = data.get("fidelity") or {}
        if not isinstance(fidelity, dict):
            raise InputError("fidelity", "must be a mapping", source)
        data = {**data, "fidelity": {**fidelity, **overrides}}
        source = f"{source} with --fidelity {','.join(f'{k}={v}' for k, v in overrides.items())}"
    scene = Scene.from_mapping(data, source=source)
    if reference is not None:
        from campaign.service.config import campaign_scene

        scene = campaign_scene(reference["context"].config(), scene)  # the campaign's analysis options
    return scene


def stored_reference(store_path, chain_id=None):
    """What ``--compare-store`` compares with: a chain's best design, path, scene and target.

    Raises
    ------
    InputError
        The store cannot be read, or has no such chain or no best design.
    """
    from campaign.report.summary import ChainContext, analysed_best, campaign_summary, find_chain
    from campaign.service.store import HDF5Store, StoreError

    store = HDF5Store(store_path)
    if not store.exists():
        raise InputError("--compare-store", "no such store", store_path)
    try:
        state = store.read()
    except StoreError as err:
        raise InputError("--compare-store", str(err), store_path) from None
    if chain_id is None:
        chain_id = campaign_summary(state)["best_chain"]
        if chain_id is None:
            raise InputError("--compare-store", "no chain has a best design yet", store_path)
    try:
        rec = find_chain(state, chain_id)
    except KeyError as err:
        raise InputError("--chain", err.args[0], store_path) from None
    if rec.best is None:
        raise InputError("--chain", f"chain {chain_id} has no best design yet", store_path)
    context = ChainContext(state)
    return {
        "store": store_path, "chain": chain_id, "rec": rec, "context": context,
        "design": analysed_best(rec, context)[0],
        "scene_source": context.state.inputs["scenes"][rec.scene][0],
        "scene_text": context.scene_text(rec.scene),
        "campaign_scene": context.scene(rec.scene),
        "evaluator": state.meta.get("evaluator", ""),
    }


def compare(result, scene, reference):
    """How far ``result``'s path is from the stored one, and the objective now and then."""
    from campaign.search.objective import score_result
    from campaign.report.summary import best_path_error, path_deviation, stored_load_factors

    rec, context = reference["rec"], reference["context"]
    base = reference["campaign_scene"].fidelity
    factors = stored_load_factors(rec, base.load_steps)
    deviation = path_deviation(rec.best["path"], factors, result.path, result.load_factors)
    # A best design scored at a prefix of its path (objective.best_prefix) is stored at the load
    # where that prefix ends: its analysis now is scored whole, as its re-analysis was.
    weights = dataclasses.replace(context.weights(), best_prefix=False)
    status, objective, terms = score_result(result, context.target(rec.target), weights)
    changed = {k: (getattr(base, k), getattr(scene.fidelity, k)) for k in base.__dataclass_fields__
               if getattr(base, k) != getattr(scene.fidelity, k)}
    stored = float(rec.best["objective"])
    target = context.target(rec.target)
    return {
        "path_error": _path_error(result.path, target, _result_onsets(result)),
        "stored_path_error": best_path_error(rec, context),
        "store": reference["store"], "chain": reference["chain"], "step": int(rec.best["step"]),
        "evaluator": reference["evaluator"],
        "fidelity_changes": {k: list(v) for k, v in changed.items()},
        "deviation": deviation,
        "stored_objective": stored, "status": status,
        "objective": objective, "terms": terms.as_dict() if terms else None,
        "objective_change": (objective - stored) if objective is not None else None,
    }


def _path_error(path, target, onsets):
    """The designer's path error (a dict with ``meets``), or None for an empty path."""
    from campaign.search.path_error import path_error

    p = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(p) == 0 or not np.all(np.isfinite(p)):
        return None
    err = path_error(p, target, onset_levels=onsets)
    return {**err.as_dict(), "meets": err.meets()}


def _result_onsets(result):
    """Levels where a disc starts to touch in an analysis (None if contact did not run)."""
    if not result.contact:
        return None if not result.effects.get("contact") else []
    active = np.array([np.asarray(level.active, dtype=bool) for level in result.contact])
    if active.ndim != 2 or len(active) != len(result.path):
        return None
    started = active & ~np.vstack([np.zeros((1, active.shape[1]), dtype=bool), active[:-1]])
    return sorted({int(i) for i in np.flatnonzero(started.any(axis=1))})


def _print_comparison(c):
    d = c["deviation"]
    print(f"compared with chain {c['chain']} (step {c['step']}) of {c['store']}:")
    if c["evaluator"] == "synthetic":
        print("  (the store was made by the synthetic evaluator: its paths are not the solver's)")
    changes = ", ".join(f"{k} {a} -> {b}" for k, (a, b) in c["fidelity_changes"].items())
    print(f"  fidelity       {changes or 'as in the campaign'}")
    if d["levels"]:
        print(f"  path moves     max {d['max']:.3e} mm, rms {d['rms']:.3e} mm, at the end {d['end']:.3e} mm "
              f"({100 * d['relative_max']:.3g} % of the stored path length {d['reference_length']:.4g} mm; "
              f"{d['levels']} levels compared by {d['by'].replace('_', ' ')}"
              + (f", up to load {d['load_reached']:.3g}" if d["load_reached"] < 1 else "") + ")")
    if c["objective"] is not None:
        rel = c["objective_change"] / c["stored_objective"] if c["stored_objective"] else float("nan")
        print(f"  objective      stored {c['stored_objective']:.8g}, now {c['objective']:.8g} "
              f"({c['objective_change']:+.3e}, {100 * rel:+.3g} %)")
    else:
        print(f"  objective      stored {c['stored_objective']:.8g}, now not scored ({c['status']})")
    for label, e in (("path error now", c["path_error"]), ("stored path   ", c["stored_path_error"])):
        if e is not None:
            kinks = "; ".join(f"{k['target_turn']:+.0f}° → {k['traced_turn']:+.0f}°"
                              + {True: " at a contact onset", False: " (no contact onset)", None: ""}[k["contact_onset"]]
                              for k in e["kinks"])
            print(f"  {label} Hausdorff {e['hausdorff']:.4g} mm ({100 * e['hausdorff_rel']:.3g} % of the target "
                  f"length), mean {e['mean']:.4g} mm, length × {e['length_ratio']:.3g}, direction "
                  f"{e['direction_error']:+.3g}°, kinks {kinks or '-'}")
