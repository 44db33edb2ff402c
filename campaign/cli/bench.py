"""``ccm-campaign bench [SCENE] [--json]``: time the solver.

Without a mix option it times random feasible designs: for each quadrature setting
the median and p90 time per analysis, the Newton iterations, the split into phases
and the ratio of a Newton iteration's time to its linear solve; it also times one
Newton iteration on the fully solid region.

The campaign mix (``--from-store STORE``, ``--campaign CONFIG`` or ``--mix FILE``)
times the designs a real campaign evaluated instead: per status the count, median,
p90 and mean time, the phases, the counted work per analysis, evaluations per
CPU-second and the estimated time of 40,000 such steps (the length of the paper's
chains) on one core: for the paper's own chain, time the mix of its own config
(``--from-store`` of a run of ``configs/paper2016-example1.yaml``). ``--save-mix
FILE`` keeps the designs, so that another build of the solver can be timed on the
same ones (``benchmarks/bench_release_mix.py``).

It also reports the cost of self-contact: ``effects.self_contact`` auto against off,
timed side by side on the same designs (the random designs always; the campaign mix
with ``--self-contact``: median and p90 over the designs that did FE work).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from solver import Design, InputError, Scene, analyze

from campaign.cli.args import PROJECT_ROOT, parse

DEFAULT_SCENE = os.path.join(PROJECT_ROOT, "configs", "scenes", "paper2016.yaml")
SETTINGS = ((1, True), (3, True), (3, False), (6, True), (7, True), (12, True), (25, False), (25, True))


def build_parser():
    parser = argparse.ArgumentParser(prog="ccm-campaign bench", description=__doc__)
    parser.add_argument("scene", nargs="?", default=DEFAULT_SCENE, help="scene YAML (default: paper2016)")
    parser.add_argument("--designs", type=int, default=20, help="feasible random designs (default 20)")
    parser.add_argument("--seed", type=int, default=2016, help="seed of the random designs")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    mix = parser.add_mutually_exclusive_group()
    mix.add_argument("--from-store", metavar="STORE", help="campaign mix: replay the chains of this store")
    mix.add_argument("--campaign", metavar="CONFIG",
                     help="campaign mix: run this campaign serially (--steps per chain), then replay it")
    mix.add_argument("--mix", metavar="FILE", help="campaign mix: a file written by --save-mix")
    parser.add_argument("--steps", type=int, default=60, help="steps per chain with --campaign (default 60)")
    parser.add_argument("--sample", type=int, help="time at most this many designs, evenly spaced over the mix")
    parser.add_argument("--save-mix", metavar="FILE", help="write the (sampled) mix of designs to FILE")
    parser.add_argument("--twins", action="store_true",
                        help="also time every design whose contact activates with contact off")
    parser.add_argument("--self-contact", action="store_true",
                        help="campaign mix: also time every design with effects.self_contact auto and off, "
                             "side by side (the cost of self-contact)")
    return parser


def random_designs(scene, count, seed, max_draws=2000):
    """``count`` designs of jittered mask grids that the solver analyses to the end.

    The grid is the scene's ``design_space.masks`` (default 10 x 8), radii are drawn
    in [0.8, 2.8] cell radii, no discs, loads of 50-800 N of either sign.
    """
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = scene.mesh.bounds
    nx, ny = (scene.extra.get("design_space") or {}).get("grid", (10, 8))
    gx, gy = np.meshgrid((np.arange(nx) + 0.5) / nx, (np.arange(ny) + 0.5) / ny, indexing="ij")
    a = scene.cell_radius
    designs = []
    for _ in range(max_draws):
        n = gx.size
        centres = np.column_stack([x0 + (x1 - x0) * gx.ravel(), y0 + (y1 - y0) * gy.ravel()])
        centres += rng.normal(0.0, 0.8 * a, centres.shape)
        masks = np.column_stack([centres, rng.uniform(0.8 * a, 2.8 * a, n), np.zeros(n), np.zeros(n)])
        design = Design(masks, rng.choice([-1, 1]) * rng.uniform(50.0, 800.0))
        if analyze(scene, design).ok:
            designs.append(design)
            if len(designs) == count:
                break
    return designs


def time_setting(scene, designs, quadrature, correction):
    scene = scene.with_changes(fidelity={"quadrature": quadrature, "gradient_correction": correction})
    totals, iterations, factorizations, phases, paths = [], [], [], {}, []
    for design in designs:
        result = analyze(scene, design)
        paths.append(result.path if result.ok else None)
        totals.append(result.timings["total"])
        iterations.append(result.newton_iterations)
        factorizations.append(result.factorizations)
        for key, value in result.timings.items():
            phases.setdefault(key, []).append(value)
    newton_time = np.sum(phases["assembly"]) + np.sum(phases["linear_solve"])
    return {
        "quadrature": quadrature,
        "gradient_correction": correction,
        "median_s": float(np.median(totals)),
        "p90_s": float(np.percentile(totals, 90)),
        "newton_iterations": float(np.median(iterations)),
        "factorizations": float(np.median(factorizations)),
        "phases_median_s": {k: float(np.median(v)) for k, v in phases.items()},
        "newton_to_solve_ratio": float(newton_time / max(np.sum(phases["linear_solve"]), 1e-12)),
        "paths": paths,
    }


def path_error(path, reference):
    """Largest distance between corresponding path points over the reference path length."""
    if path is None or reference is None or path.shape != reference.shape:
        return float("nan")
    length = np.sum(np.linalg.norm(np.diff(reference, axis=0), axis=1))
    return float(np.max(np.linalg.norm(path - reference, axis=1)) / max(length, 1e-12))


def add_path_errors(rows):
    """Median path error of every setting against the 25-point corrected rule."""
    reference = next(r for r in rows if r["quadrature"] == 25 and r["gradient_correction"])
    for row in rows:
        errors = [path_error(p, q) for p, q in zip(row["paths"], reference["paths"])]
        row["path_error_median"] = float(np.nanmedian(errors)) if np.any(np.isfinite(errors)) else None
        row["path_error_max"] = float(np.nanmax(errors)) if np.any(np.isfinite(errors)) else None
    for row in rows:
        del row["paths"]


def disc_designs(scene, designs):
    """The same designs with a rigid disc (f = 0.3) in every mask of radius >= 2 cell radii.

    Only designs whose discs clear the material at rest are kept.
    """
    out = []
    for design in designs:
        masks = design.masks.copy()
        big = masks[:, 2] >= 2.0 * scene.cell_radius
        masks[big, 3], masks[big, 4] = 1.0, 0.3
        candidate = Design(masks, design.load)
        if big.any() and analyze(scene, candidate).status.value != "infeasible":
            out.append(candidate)
    return out


def time_contact(scene, designs):
    """Median time with contact and broad-phase pruning, without pruning, and contact off."""
    import solver.contact.discs as discs

    def median_time(sc):
        results = [analyze(sc, d) for d in designs]
        return float(np.median([r.timings["total"] for r in results])), results

    pruned, results = median_time(scene)
    discs.PRUNE = False
    try:
        unpruned, _ = median_time(scene)
    finally:
        discs.PRUNE = True
    off, _ = median_time(scene.with_changes(effects={"contact": "off"}))
    touching = sum(bool(r.contact and np.any([lvl.active.any() for lvl in r.contact])) for r in results)
    share = [r.timings["contact"] / r.timings["total"] for r in results if r.timings["total"] > 0]
    return {
        "designs": len(designs),
        "designs_with_active_contact": int(touching),
        "median_s_contact_pruned": pruned,
        "median_s_contact_unpruned": unpruned,
        "median_s_contact_off": off,
        "contact_share_of_time_median": float(np.median(share)) if share else 0.0,
    }


def time_self_contact(scene, designs, repeats=3):
    """Median and p90 analysis time with ``effects.self_contact`` auto against off.

    Each design is timed with both switches side by side, alternating, ``repeats``
    times (best of the repeats), so that a changing machine load affects both equally.
    Also counts the designs where members touched (auto) and where the boundary
    crossed itself without self-contact (off).
    """
    auto_scene = scene.with_changes(effects={"self_contact": "auto"})
    off_scene = scene.with_changes(effects={"self_contact": "off"})
    t_auto, t_off, touched, crossed, built = [], [], 0, 0, 0
    for design in designs:
        best = {"auto": np.inf, "off": np.inf}
        for _ in range(repeats):
            for key, sc in (("auto", auto_scene), ("off", off_scene)):
                result = analyze(sc, design)
                best[key] = min(best[key], result.timings["total"])
                if key == "auto":
                    auto_result = result
                else:
                    off_result = result
        t_auto.append(best["auto"])
        t_off.append(best["off"])
        built += bool(auto_result.effects.get("self_contact"))
        touched += auto_result.touches_itself is not None
        crossed += off_result.crosses_itself
    ratio = np.array(t_auto) / np.array(t_off)
    return {
        "designs": len(designs),
        "designs_term_built": int(built),
        "designs_touching_itself": int(touched),
        "designs_crossing_without": int(crossed),
        "median_s_auto": float(np.median(t_auto)), "p90_s_auto": float(np.percentile(t_auto, 90)),
        "median_s_off": float(np.median(t_off)), "p90_s_off": float(np.percentile(t_off, 90)),
        "median_ratio": float(np.median(ratio)),
    }


def solid_newton_iteration_ms(scene):
    solid = scene.with_changes(smoothing={"remove_unaffected_cells": False},
                               fidelity={"load_steps": 10})
    result = analyze(solid, Design(np.zeros((0, 5)), 200.0))
    per_iter = (result.timings["total"] - result.timings["mesh"] - result.timings["shape_functions"])
    return 1e3 * per_iter / max(result.newton_iterations, 1), 2 * len(result.nodes), result.newton_iterations, result.factorizations


def main(argv=None):
    parser = build_parser()
    args, code = parse(parser, argv)
    if args is None:
        return code
    if args.from_store or args.campaign or args.mix:
        return mix_main(args)
    try:
        scene = Scene.from_yaml(args.scene)
    except InputError as err:
        print(f"ccm-campaign bench: {err}", file=sys.stderr)
        return 2
    if not 1 <= args.designs <= 10_000:
        print("ccm-campaign bench: --designs: must be between 1 and 10000", file=sys.stderr)
        return 2
    analyze(scene, Design(np.zeros((0, 5)), 1.0))  # compile the kernels outside the timings
    t0 = time.perf_counter()
    designs = random_designs(scene, args.designs, args.seed)
    if not designs:
        print(f"ccm-campaign bench: no feasible random design of {scene.name} found", file=sys.stderr)
        return 1
    report = {
        "scene": scene.name,
        "designs": len(designs),
        "drawing_s": time.perf_counter() - t0,
        "analysis": [time_setting(scene, designs, q, c) for q, c in SETTINGS],
    }
    add_path_errors(report["analysis"])
    with_discs = disc_designs(scene, designs)
    if with_discs:
        report["contact"] = time_contact(scene, with_discs)
    report["self_contact"] = time_self_contact(scene, designs + with_discs)
    ms, unknowns, iters, factors = solid_newton_iteration_ms(scene)
    report.update(solid_newton_iteration_ms=ms, solid_unknowns=unknowns, solid_newton_iterations=iters,
                  solid_factorizations=factors)
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        _print_table(report)
    return 0


def _print_table(report):
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{report['scene']}: {report['designs']} feasible random designs, one core")
    for column in ("points/tri", "correction", "median s", "p90 s", "Newton it", "factor", "mesh", "shape fn",
                   "assembly", "solve", "iter/solve", "path err"):
        table.add_column(column, justify="right")
    for row in report["analysis"]:
        ph = row["phases_median_s"]
        table.add_row(str(row["quadrature"]), "yes" if row["gradient_correction"] else "no",
                      f"{row['median_s']:.3f}", f"{row['p90_s']:.3f}", f"{row['newton_iterations']:.0f}",
                      f"{row['factorizations']:.0f}",
                      *(f"{1e3 * ph[k]:.1f} ms" for k in ("mesh", "shape_functions", "assembly", "linear_solve")),
                      f"{row['newton_to_solve_ratio']:.2f}",
                      "-" if row["path_error_median"] is None else f"{row['path_error_median']:.1e}")
    console = Console() if sys.stdout.isatty() else Console(width=150)
    console.print(table)
    console.print("path err: median over the designs of the largest distance to the path of the "
                  "25-point corrected rule, over that path's length")
    if "contact" in report:
        c = report["contact"]
        console.print(f"contact: {c['designs']} designs with discs ({c['designs_with_active_contact']} touching): "
                      f"median {c['median_s_contact_pruned']:.3f} s with broad-phase pruning, "
                      f"{c['median_s_contact_unpruned']:.3f} s without, {c['median_s_contact_off']:.3f} s with "
                      f"contact off; contact code {100 * c['contact_share_of_time_median']:.0f} % of the time")
    sc = report["self_contact"]
    console.print(f"self-contact: {sc['designs']} designs ({sc['designs_term_built']} with the term built, "
                  f"{sc['designs_touching_itself']} touching themselves; {sc['designs_crossing_without']} cross "
                  f"themselves with self_contact off): auto median {sc['median_s_auto']:.3f} s, p90 "
                  f"{sc['p90_s_auto']:.3f} s; off median {sc['median_s_off']:.3f} s, p90 {sc['p90_s_off']:.3f} s; "
                  f"median ratio auto/off {sc['median_ratio']:.2f}")
    console.print(f"fully solid region: {report['solid_unknowns']} unknowns, "
                  f"{report['solid_newton_iteration_ms']:.2f} ms per Newton iteration "
                  f"({report['solid_newton_iterations']} iterations, "
                  f"{report['solid_factorizations']} factorisations, 10 load steps)")


# -- the campaign mix ----------------------------------------------------------------
def load_mix(args):
    """The mix named by the arguments; raises InputError/ValueError/OSError with a message."""
    from campaign.studies.campaign_mix import Mix, replay

    if args.mix:
        return Mix.load(args.mix)
    if args.campaign:
        import tempfile

        from campaign.cli import run

        if not 1 <= args.steps <= 100_000:
            raise InputError("--steps", "must be between 1 and 100000")
        with tempfile.TemporaryDirectory() as tmp:
            store = os.path.join(tmp, "mix.h5")
            code = run.main([args.campaign, "--serial", "--steps", str(args.steps), "--output", store,
                             "--progress", "quiet"])
            if code != 0:
                raise InputError("--campaign", f"the campaign run ended with exit code {code}")
            return replay(*store_histories(store))
    return replay(*store_histories(args.from_store))


def store_histories(path):
    """The campaign config and the chains' recorded histories of a store."""
    import json as _json

    from campaign.service.config import CampaignConfig
    from campaign.service.store import HDF5Store

    if not os.path.exists(path):
        raise InputError("--from-store", f"{path}: no such store")
    state = HDF5Store(path).read()
    files = dict(state.inputs["scenes"]) | dict(state.inputs["targets"]) | dict(state.inputs["files"])
    config = CampaignConfig(state.meta["config_source"], state.meta["config_text"],
                            _json.loads(state.meta["config_json"]), files)
    histories = [{"status": rec.history.get("status", []), "objective": rec.history.get("objective", []),
                  "accepted": [(a["step"], a["masks"], a["load"]) for a in rec.accepted],
                  "migrations": np.asarray((rec.state or {}).get("migrations", np.zeros((0, 2))),
                                           dtype=np.int64).reshape(-1, 2).tolist()}
                 for rec in state.chains]
    return config, histories


def mix_main(args):
    from campaign.studies.campaign_mix import summarize, time_mix

    if args.sample is not None and args.sample < 1:
        print("ccm-campaign bench: --sample: must be >= 1", file=sys.stderr)
        return 2
    try:
        mix = load_mix(args).subset(args.sample)
    except (InputError, ValueError, OSError, KeyError) as err:
        print(f"ccm-campaign bench: {err}", file=sys.stderr)
        return 2
    if args.save_mix:
        mix.save(args.save_mix)
    scenes = mix.scene_objects()
    for scene in scenes:  # compile the kernels outside the timings
        analyze(scene, Design(np.zeros((0, 5)), 1.0))
    rows = time_mix(mix, twins=args.twins)
    report = {"mix": summarize(rows), "mix_wall": summarize(rows, clock="wall_s")}
    if args.self_contact:
        from campaign.studies.campaign_mix import summarize_self_contact, time_self_contact

        pairs = time_self_contact(mix)
        report["self_contact"] = summarize_self_contact(pairs)
        report["self_contact_wall"] = summarize_self_contact(pairs, clock="wall_s")
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        _print_mix(report["mix"])
        if args.self_contact:
            _print_self_contact_mix(report["self_contact"])
    return 0


def _print_self_contact_mix(s):
    if not s["fe_designs"]:
        print("self-contact: no design of the mix did FE work")
        return
    a, o = s["auto"], s["off"]
    print(f"self-contact on the mix ({s['fe_designs']} of {s['designs']} designs did FE work, CPU time, auto and off "
          f"side by side): auto median {a['median_s']:.3f} s, p90 {a['p90_s']:.3f} s; off median "
          f"{o['median_s']:.3f} s, p90 {o['p90_s']:.3f} s; auto / off: median {s['median_ratio']:.2f}, p90 "
          f"{s['p90_ratio']:.2f}, per-design median {s['per_design_ratio_median']:.2f}; term built for "
          f"{s['built']}, {s['touching']} touch themselves, {s['crossing_off']} cross themselves with off")


def _print_mix(s):
    from rich.console import Console
    from rich.table import Table

    console = Console() if sys.stdout.isatty() else Console(width=150)
    table = Table(title=f"campaign mix: {s['designs']} evaluated designs, one core, CPU time")
    for column in ("status", "n", "median s", "p90 s", "mean s", "share"):
        table.add_column(column, justify="right")
    for status, row in s["by_status"].items():
        table.add_row(status, str(row["n"]), f"{row['median_s']:.3f}", f"{row['p90_s']:.3f}",
                      f"{row['mean_s']:.3f}", f"{100 * row['share']:.1f} %")
    console.print(table)
    phases = ", ".join(f"{k} {v:.1f} s" for k, v in s["phases_s"].items() if k != "total")
    console.print(f"phases (summed): {phases}")
    work = ", ".join(f"{k.replace('_', ' ')} {v:.1f}" for k, v in s["per_analysis"].items())
    console.print(f"per analysis with FE work: {work}")
    console.print(f"failed analyses: {100 * s['failed_share']:.1f} % of the time; converged "
                  f"{100 * s['converged_fraction']:.1f} % of the designs")
    if "contact_to_free_ratio_median" in s:
        console.print(f"contact / contact-free twin: median {s['contact_to_free_ratio_median']:.2f} over "
                      f"{s['contact_twins']} designs whose contact activates")
    console.print(f"{s['evaluations_per_cpu_s']:.2f} evaluations per CPU-second: 40,000 steps like these (the "
                  f"length of the paper's chains) take about {s['paper_chain_hours']:.2f} h of one core; the paper's "
                  "own chain is estimated from its own mix (docs/performance.md)")
