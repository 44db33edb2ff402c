"""``ccm-campaign bench [SCENE] [--json]``: time the solver on random feasible designs.

For each quadrature setting it reports the median and p90 time per analysis, the
Newton iterations, the split into phases and the ratio of a Newton iteration's time
to its linear solve; it also times one Newton iteration on the fully solid region.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from solver import Design, InputError, Scene, analyze

DEFAULT_SCENE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                             "configs", "scenes", "paper2016.yaml")
SETTINGS = ((1, True), (3, True), (3, False), (7, True), (25, False), (25, True))


def build_parser():
    parser = argparse.ArgumentParser(prog="ccm-campaign bench", description=__doc__)
    parser.add_argument("scene", nargs="?", default=DEFAULT_SCENE, help="scene YAML (default: paper2016)")
    parser.add_argument("--designs", type=int, default=20, help="feasible random designs (default 20)")
    parser.add_argument("--seed", type=int, default=2016, help="seed of the random designs")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    return parser


def random_designs(scene, count, seed, max_draws=2000):
    """``count`` designs of jittered 10 x 8 mask grids that the solver analyses to the end."""
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = scene.mesh.bounds
    gx, gy = np.meshgrid((np.arange(10) + 0.5) / 10, (np.arange(8) + 0.5) / 8, indexing="ij")
    designs = []
    for _ in range(max_draws):
        n = gx.size
        centres = np.column_stack([x0 + (x1 - x0) * gx.ravel(), y0 + (y1 - y0) * gy.ravel()])
        centres += rng.normal(0.0, 0.8, centres.shape)
        masks = np.column_stack([centres, rng.uniform(0.8, 2.8, n), np.zeros(n), np.zeros(n)])
        design = Design(masks, rng.choice([-1, 1]) * rng.uniform(50.0, 800.0))
        if analyze(scene, design).ok:
            designs.append(design)
            if len(designs) == count:
                break
    return designs


def time_setting(scene, designs, quadrature, correction):
    scene = scene.with_changes(fidelity={"quadrature": quadrature, "gradient_correction": correction})
    totals, iterations, phases = [], [], {}
    for design in designs:
        result = analyze(scene, design)
        totals.append(result.timings["total"])
        iterations.append(result.newton_iterations)
        for key, value in result.timings.items():
            phases.setdefault(key, []).append(value)
    newton_time = np.sum(phases["assembly"]) + np.sum(phases["linear_solve"])
    return {
        "quadrature": quadrature,
        "gradient_correction": correction,
        "median_s": float(np.median(totals)),
        "p90_s": float(np.percentile(totals, 90)),
        "newton_iterations": float(np.median(iterations)),
        "phases_median_s": {k: float(np.median(v)) for k, v in phases.items()},
        "newton_to_solve_ratio": float(newton_time / max(np.sum(phases["linear_solve"]), 1e-12)),
    }


def solid_newton_iteration_ms(scene):
    solid = scene.with_changes(smoothing={"remove_unaffected_cells": False},
                               fidelity={"load_steps": 10})
    result = analyze(solid, Design(np.zeros((0, 5)), 200.0))
    per_iter = (result.timings["total"] - result.timings["mesh"] - result.timings["shape_functions"])
    return 1e3 * per_iter / max(result.newton_iterations, 1), 2 * len(result.nodes), result.newton_iterations


def main(argv=None):
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:
        return int(stop.code or 0)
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
    report = {
        "scene": scene.name,
        "designs": len(designs),
        "drawing_s": time.perf_counter() - t0,
        "analysis": [time_setting(scene, designs, q, c) for q, c in SETTINGS],
    }
    ms, unknowns, iters = solid_newton_iteration_ms(scene)
    report.update(solid_newton_iteration_ms=ms, solid_unknowns=unknowns, solid_newton_iterations=iters)
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        _print_table(report)
    return 0


def _print_table(report):
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{report['scene']}: {report['designs']} feasible random designs, one core")
    for column in ("points/tri", "correction", "median s", "p90 s", "Newton it", "mesh", "shape fn",
                   "assembly", "solve", "iter/solve"):
        table.add_column(column, justify="right")
    for row in report["analysis"]:
        ph = row["phases_median_s"]
        table.add_row(str(row["quadrature"]), "yes" if row["gradient_correction"] else "no",
                      f"{row['median_s']:.3f}", f"{row['p90_s']:.3f}", f"{row['newton_iterations']:.0f}",
                      *(f"{1e3 * ph[k]:.1f} ms" for k in ("mesh", "shape_functions", "assembly", "linear_solve")),
                      f"{row['newton_to_solve_ratio']:.2f}")
    console = Console()
    console.print(table)
    console.print(f"fully solid region: {report['solid_unknowns']} unknowns, "
                  f"{report['solid_newton_iteration_ms']:.2f} ms per Newton iteration "
                  f"({report['solid_newton_iterations']} iterations)")
