"""Write the target suite's files: analytic targets and planted ones, split into two halves.

The suite (:mod:`campaign.studies.target_suite`, docs/synthesis.md section 12) lives in
``configs/targets/suite/``: one target file per target under ``<scene>/``, the design
of every planted target beside it (``<name>-design.yaml``, so that anyone can trace it
again with ``ccm-campaign evaluate``), and ``index.yaml``, which lists every target
with its scene, family, half and what was drawn.

Usage::

    python benchmarks/target_suite.py                 # analytic targets; keeps planted ones
    python benchmarks/target_suite.py --plant 2       # also plant 2 a scene (analyses; minutes)

Planting analyses seeded random designs (:func:`campaign.studies.random_designs.draw`,
families ``discs`` and ``mutation``; on the paper scene first the main job's best
designs) on each scene with the main job's rest rule
(``rest_overlap: drop``) and keeps the first ones whose traced path turns at a contact
(:func:`campaign.studies.target_suite.planted_target`).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from campaign.studies import target_suite as suite  # noqa: E402

DEFAULT_OUT = os.path.join(ROOT, "configs", "targets", "suite")
#: Seed of the suite as shipped.
SEED = 2027
#: Random designs tried per scene when planting.
MAX_DRAWS = 400
#: Designs that are tried first when planting on a scene (the main job's best designs that
#: turn at a contact; tests/hard/designs/).
PLANTED_DESIGNS = {"paper2016": ["tests/hard/designs/mainjob-chain5.yaml", "tests/hard/designs/mainjob-chain3.yaml"]}


def result_onset_levels(result):
    """Levels where a contact starts in an analysis result: each disc's first touch and the
    first level of self-contact."""
    levels = set()
    active = [np.asarray(level.active, dtype=bool).ravel() for level in result.contact]
    for disc in range(len(active[0]) if active else 0):
        touched = [k for k, a in enumerate(active) if disc < len(a) and a[disc]]
        if touched:
            levels.add(touched[0])
    own = [k for k, level in enumerate(result.self_contact) if np.any(level.touching)]
    if own:
        levels.add(own[0])
    return sorted(levels)


def plant(scene_name, count, seed, max_draws=MAX_DRAWS):
    """Up to ``count`` planted targets of one scene, with their designs: first from the
    design files of :data:`PLANTED_DESIGNS`, then from seeded random draws."""
    from solver import analyze
    from solver.inputs.design import Design
    from solver.inputs.scene import Scene

    from campaign.studies.random_designs import draw, scene_space

    scene = Scene.from_yaml(os.path.join(ROOT, "configs", "scenes", f"{scene_name}.yaml"))
    scene = scene.with_changes(contact={"rest_overlap": "drop"})
    space = scene_space(scene)

    def candidates():
        for rel in PLANTED_DESIGNS.get(scene_name, ()):
            data = yaml.safe_load(open(os.path.join(ROOT, rel)))
            yield rel, Design(np.asarray(data["masks"], dtype=float), float(data["load"]))
        for i in range(max_draws):
            kind, index = ("discs", "mutation")[i % 2], i // 2
            yield f"random {kind}/{seed}/{index}", draw(space, kind, seed, index, anchor=scene.input_point)

    found = []
    for source, design in candidates():
        result = analyze(scene, design, deadline=60.0)
        if not result.ok:
            continue
        target = suite.planted_target(scene_name, len(found), result.path, result.load_factors,
                                      result_onset_levels(result), source)
        if target is not None:
            found.append((target, design))
            print(f"  {target.name}: {source}, {target.params['length']:.2f} mm, "
                  f"turn {target.params['turn']:+.0f} deg at a contact", flush=True)
            if len(found) == count:
                break
    return found


def write_target(out, target, design=None):
    """Write one target file (and a planted target's design); returns its path relative to ``out``."""
    rel = os.path.join(target.scene, f"{target.name}.yaml")
    os.makedirs(os.path.join(out, target.scene), exist_ok=True)
    data = {"points": [[round(float(x), 6), round(float(y), 6)] for x, y in target.points], "note": target.note()}
    with open(os.path.join(out, rel), "w") as fh:
        fh.write(f"# Target {target.name} of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).\n")
        yaml.safe_dump(data, fh, sort_keys=False)
    if design is not None:
        with open(os.path.join(out, target.scene, f"{target.name}-design.yaml"), "w") as fh:
            fh.write(f"# The design whose traced path is target {target.name}: ccm-campaign evaluate "
                     f"configs/scenes/{target.scene}.yaml --design <this file> (with contact.rest_overlap drop).\n")
            yaml.safe_dump({"load": float(design.load), "masks": np.asarray(design.masks).round(12).tolist()},
                           fh, sort_keys=False)
    return rel


def kept_planted(out, seed):
    """Planted targets already in ``out``'s index (re-read from their files)."""
    index_path = os.path.join(out, "index.yaml")
    if not os.path.exists(index_path):
        return []
    rows = yaml.safe_load(open(index_path))["targets"]
    kept = []
    for row in rows:
        if row["family"] == "planted":
            points = np.asarray(yaml.safe_load(open(os.path.join(out, row["file"])))["points"], dtype=float)
            kept.append(suite.SuiteTarget(row["name"], row["scene"], "planted", points, row["params"]))
    return kept


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=DEFAULT_OUT)
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--plant", type=int, default=0, help="planted targets to draw per scene (0: keep)")
    args = parser.parse_args(argv)
    targets, designs = suite.analytic_targets(args.seed), {}
    if args.plant:
        for scene in suite.SCENES:
            print(f"planting on {scene}", flush=True)
            for target, design in plant(scene, args.plant, args.seed):
                targets.append(target)
                designs[target.name] = design
    else:
        targets += kept_planted(args.out, args.seed)
    rows = []
    for t in suite.split(targets, args.seed):
        rel = write_target(args.out, t, designs.get(t.name))
        rows.append({"name": t.name, "scene": t.scene, "family": t.family, "half": t.half, "file": rel,
                     "params": _plain(t.params)})
    with open(os.path.join(args.out, "index.yaml"), "w") as fh:
        fh.write("# The target suite: every target with its scene, family and half (benchmarks/target_suite.py).\n")
        yaml.safe_dump({"seed": args.seed, "targets": rows}, fh, sort_keys=False)
    halves = {h: sum(r["half"] == h for r in rows) for h in suite.HALVES}
    print(f"{len(rows)} targets in {args.out}: {halves}")
    return 0


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return round(float(value), 6)
    if isinstance(value, np.integer):
        return int(value)
    return value


if __name__ == "__main__":
    sys.exit(main())
