"""``ccm-campaign evaluate SCENE.yaml [--design FILE]``: analyse one design."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from solver import Design, InputError, Scene, analyze


def build_parser():
    parser = argparse.ArgumentParser(prog="ccm-campaign evaluate", description=__doc__)
    parser.add_argument("scene", help="scene YAML file")
    parser.add_argument("--design", help="design YAML file (masks and load); default: no masks, --load")
    parser.add_argument("--load", type=float, default=100.0, help="input load (N) when no design file is given")
    parser.add_argument("--json", action="store_true", help="print machine-readable JSON")
    parser.add_argument("--png", help="draw the undeformed and deformed continuum and the path")
    parser.add_argument("--vtu", help="write the mesh with every converged displacement for ParaView")
    parser.add_argument("--deadline", type=float, help="wall-clock budget (s)")
    return parser


def main(argv=None):
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:
        return int(stop.code or 0)
    try:
        scene = Scene.from_yaml(args.scene)
        design = Design.from_yaml(args.design) if args.design else Design(np.zeros((0, 5)), args.load)
    except InputError as err:
        print(f"ccm-campaign evaluate: {err}", file=sys.stderr)
        return 2
    if args.deadline is not None and not (args.deadline > 0 and np.isfinite(args.deadline)):
        print("ccm-campaign evaluate: --deadline: must be a positive number of seconds", file=sys.stderr)
        return 2
    result = analyze(scene, design, deadline=args.deadline)
    if args.json:
        print(json.dumps(result_summary(result), indent=1))
    else:
        _print_text(result)
    if args.png:
        from .figures import save_analysis_png

        save_analysis_png(result, args.png)
    if args.vtu and len(result.cells):
        from .vtu import write_vtu

        write_vtu(args.vtu, result.nodes, result.cells, result.displacements, result.load_factors)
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
    print("timings (ms)     " + ", ".join(f"{k} {1e3 * v:.1f}" for k, v in result.timings.items()))
    if len(result.path):
        print("path (mm)        load   x          y")
        for f, (x, y) in zip(result.load_factors, result.path):
            print(f"                 {f:.3f}  {x:10.5f} {y:10.5f}")
