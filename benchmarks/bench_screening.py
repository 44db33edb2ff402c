"""Screening by fidelity: how often a cheap analysis would reject a candidate the search fidelity accepts.

A hill climber accepts a mutant only if its objective beats its parent's. With
``evaluation.screen_margin`` m, a mutant is analysed at the search fidelity
(``evaluation.subcell``) only when its objective at the scene's own fidelity (one element per
cell) is at most (1 + m) times the parent's objective at the search fidelity. This benchmark
draws mutants the way a chain does (the campaign's mutation operator, ``rng`` seeded per
mutant) around given parents (by default the best designs of the README's main job and the
campaign's initial design), analyses each at both fidelities, and prints for each margin
the share of mutants analysed in full, the false rejections (mutants that beat their
parent at the search fidelity but are screened out) and the CPU time per mutant.

    python benchmarks/bench_screening.py [--config configs/sweep.yaml] [--mutants 30] [--subcell 1]
"""

from __future__ import annotations

import argparse
import glob
import math
import os
import sys
import time
import zlib

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

MARGINS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 1.0)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=os.path.join(ROOT, "configs", "sweep.yaml"))
    p.add_argument("--parents", nargs="*", help="design YAML files (default: tests/hard/designs/mainjob-*.yaml "
                                                "and the campaign's initial design)")
    p.add_argument("--mutants", type=int, default=30, help="mutants per parent")
    p.add_argument("--subcell", type=int, default=1, help="the search fidelity's fidelity.subcell")
    args = p.parse_args(argv)

    import solver
    from campaign.search.mutation import mutate
    from campaign.search.objective import ObjectiveWeights, score_result
    from campaign.service.config import campaign_scene, chain_settings, load_config

    config = load_config(args.config)
    settings = chain_settings(config)
    path = config.data["chains"]["scenes"][0]
    scene = campaign_scene(config.data, solver.Scene.from_mapping(config.parsed_file(path), source=path))
    weights = ObjectiveWeights.from_mapping(config.data["objective"], source=config.source)
    space, targets = settings.spaces[0], settings.targets
    parents = _parents(args.parents, settings.initial[0])
    fine = scene.with_changes(fidelity={"subcell": args.subcell})

    def score(sc, design, target):
        cpu = time.process_time()
        result = solver.analyze(sc, design, deadline=600.0)
        status, objective, _ = score_result(result, target, weights)
        return (objective if status == "converged" else math.inf), time.process_time() - cpu

    rows = []
    for name, parent, target in [(n, d, t) for n, d in parents for t in targets]:
        f_parent, _ = score(fine, parent, target)
        if not math.isfinite(f_parent):
            print(f"{name} / {target.name}: parent fails at subcell {args.subcell}; skipped", file=sys.stderr)
            continue
        for k in range(args.mutants):
            rng = np.random.default_rng(np.random.SeedSequence(entropy=2016, spawn_key=(zlib.crc32(name.encode()), k)))
            child = mutate(parent, space, rng, settings.mutation)
            f0, t0 = score(scene, child, target)
            f1, t1 = score(fine, child, target)
            rows.append((f_parent, f0, f1, t0, t1))
        print(f"{name} / {target.name}: {args.mutants} mutants", file=sys.stderr)
    print(summary(np.array(rows), args.subcell))


def _parents(paths, initial):
    from solver import Design

    default = not paths
    if default:
        paths = sorted(glob.glob(os.path.join(ROOT, "tests", "hard", "designs", "mainjob-*.yaml")))
    out = [(os.path.splitext(os.path.basename(p))[0], Design.from_yaml(p)) for p in paths]
    return out + [("initial", initial)] if default else out


def summary(rows, subcell):
    """The table: per margin, full analyses, false rejections and CPU per mutant."""
    f_parent, f0, f1, t0, t1 = rows.T
    better = f1 < f_parent
    lines = [f"{len(rows)} mutants; {int(better.sum())} beat their parent at subcell {subcell}; "
             f"CPU per analysis: subcell 0 {np.mean(t0):.2f} s, subcell {subcell} {np.mean(t1):.2f} s",
             "", "| margin | analysed in full | false rejections | CPU s per mutant | vs always full |",
             "|---:|---:|---:|---:|---:|"]
    for m in MARGINS:
        passed = f0 <= f_parent * (1.0 + m)
        missed = int(np.count_nonzero(better & ~passed))
        cpu = float(np.mean(t0 + np.where(passed, t1, 0.0)))
        lines.append(f"| {m:g} | {100 * passed.mean():.0f} % | {missed} of {int(better.sum())} | {cpu:.2f} "
                     f"| {cpu / np.mean(t1):.2f}× |")
    lines.append(f"| always full | 100 % | 0 | {np.mean(t1):.2f} | 1.00× |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
