"""What the contact pruning saves, and that it changes no path.

For each case the analysis runs with ``solver.contact.discs.PRUNE`` True and False,
interleaved (so a loaded machine slows both alike), best of ``--repeats``; printed:
the two times, their ratio and the largest path difference (mm, expected 0.0).

Cases: a 20 x 3 cell cantilever with 30 discs out of its reach (what pruning is
for), and seeded contact-rich paper-scene designs ("discs" family) with mu = 0 and
mu = 0.3 (what campaigns evaluate; every disc there is within reach).

Usage::

    python benchmarks/bench_pruning.py --designs 8 --repeats 3
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import solver.contact.discs as contact_module
from solver import Design, Scene, analyze

from campaign.studies.random_designs import draw, scene_space

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def far_disc_cantilever():
    """The cantilever of the tests with 30 discs far beyond its reach, and its load."""
    far = [{"center": [200.0 + 20.0 * k, 300.0], "radius": 5.0} for k in range(30)]
    scene = Scene.from_mapping({
        "domain": {"cells_x": 20, "cells_y": 3, "cell_radius": 1.0},
        "supports": [{"box": [-0.1, -1.0, 0.1, 10.0], "fix": "xy"}],
        "input": {"point": [17.3, 4.75], "direction": [0.0, -1.0]},
        "output": {"point": [34.64, 2.0]},
        "obstacles": far,
        "smoothing": {"passes": 0, "remove_unaffected_cells": False},
        "effects": {"geometric_nonlinearity": True, "contact": "auto"},
        "fidelity": {"load_steps": 10},
    })
    return scene, Design(np.zeros((0, 5)), 300.0)


def compare(scene, design, repeats):
    """(pruned s, unpruned s, largest path difference mm, status, contact ran)."""
    best, paths = {True: np.inf, False: np.inf}, {}
    for _ in range(repeats):
        for prune in (True, False):
            contact_module.PRUNE = prune
            t0 = time.perf_counter()
            result = analyze(scene, design, deadline=600.0)
            best[prune] = min(best[prune], time.perf_counter() - t0)
            paths[prune] = result
    contact_module.PRUNE = True
    a, b = paths[True], paths[False]
    diff = float(np.abs(a.path - b.path).max()) if a.path.shape == b.path.shape and a.path.size else float("nan")
    return best[True], best[False], diff, a.status.value, a.effects


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", type=int, default=8, help="paper-scene designs drawn per friction value")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args(argv)
    cases = [("cantilever, 30 far discs", *far_disc_cantilever())]
    paper = Scene.from_yaml(os.path.join(ROOT, "configs", "scenes", "paper2016.yaml"))
    space = scene_space(paper)
    for mu in (0.0, 0.3):
        scene = paper.with_changes(effects={"friction": mu})
        cases += [(f"paper discs#{i} mu={mu}", scene, draw(space, "discs", args.seed, i)) for i in range(args.designs)]
    print(f"{'case':28s} {'status':10s} {'contact':>7s} {'friction':>8s} {'pruned s':>9s} {'unpruned s':>10s} "
          f"{'ratio':>6s} {'max |dpath| mm':>14s}")
    for name, scene, design in cases:
        pruned, unpruned, diff, status, effects = compare(scene, design, args.repeats)
        if status == "infeasible":
            continue
        print(f"{name:28s} {status:10s} {str(effects.get('contact')):>7s} {str(effects.get('friction')):>8s} "
              f"{pruned:9.3f} {unpruned:10.3f} {unpruned / pruned:6.2f} {diff:14.3g}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
