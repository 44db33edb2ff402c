"""``ccm-campaign stress [SCENE] [--count N]``: analyse many random designs.

Draws designs from the mutation distribution around the initial design and from
uniform random designs of the scene's design space (``campaign/studies/random_designs.py``),
analyses each with a deadline, and prints the status histogram, the time
distribution and the slowest cases. Exit code 0 when every result is sound (no
exception, NaN, incomplete converged path or hang), 1 otherwise, 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

from solver import InputError, Scene

from campaign.cli.args import PROJECT_ROOT, parse
from campaign.studies.random_designs import KINDS

DEFAULT_SCENE = os.path.join(PROJECT_ROOT, "configs", "scenes", "paper2016.yaml")


def build_parser():
    parser = argparse.ArgumentParser(prog="ccm-campaign stress", description=__doc__.split("\n\n")[1])
    parser.add_argument("scene", nargs="?", default=DEFAULT_SCENE, help="scene YAML (default: paper2016)")
    parser.add_argument("--count", type=int, default=200, help="designs to analyse (default 200)")
    parser.add_argument("--seed", type=int, default=7, help="seed of the draws (default 7)")
    parser.add_argument("--deadline", type=float, default=5.0, help="wall-clock budget per analysis, s (default 5)")
    parser.add_argument("--kinds", default="mutation,uniform,sparse,discs",
                        help=f"comma-separated design families, of {', '.join(KINDS)} (default: all)")
    parser.add_argument("--preset", choices=("draft", "standard", "paper"),
                        help="replace the scene's fidelity by a preset of campaign/studies/accuracy.py")
    parser.add_argument("--slowest", type=int, default=8, help="slowest cases to list (default 8)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of Markdown")
    parser.add_argument("--docs", metavar="FILE", help="also write the summary into FILE (e.g. docs/accuracy.md)")
    parser.add_argument("--save", metavar="DIR", help="write the design files of the slowest and unsound cases here")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return parser


def main(argv=None):
    parser = build_parser()
    args, code = parse(parser, argv)
    if args is None:
        return code
    try:
        scene, space, kinds = _checked(args)
    except InputError as err:
        print(f"ccm-campaign stress: {err}", file=sys.stderr)
        return 2
    from solver import Design, analyze

    from campaign.studies.stress import markdown, report, run_sweep

    analyze(scene, Design(space.initial_design().masks, 1.0))  # compile the kernels outside the timings

    def progress(i, record):
        if not args.quiet and ((i + 1) % 50 == 0 or record.problems):
            flag = f"  UNSOUND: {'; '.join(record.problems)}" if record.problems else ""
            print(f"stress: {i + 1}/{args.count} {record.kind}#{record.index} {record.status}{flag}",
                  file=sys.stderr)

    records = run_sweep(scene, space, args.count, args.seed, args.deadline, kinds, progress)
    summary = report(records, scene.name, args.seed, args.deadline, args.slowest)
    text = markdown(summary)
    print(json.dumps(summary, indent=1) if args.json else text)
    if args.docs:
        from campaign.studies.accuracy import write_doc_section

        command = f"ccm-campaign stress {_shown(args.scene)} --count {args.count} --seed {args.seed} " \
                  f"--deadline {args.deadline:g}" + (f" --preset {args.preset}" if args.preset else "")
        key = "stress" if not args.preset else f"stress-{args.preset}"
        write_doc_section(args.docs, key, f"`{command}`\n\n{text}")
    if args.save:
        _save_cases(args.save, summary, space, args.seed, scene)
    return 1 if summary["problems"] else 0


def _checked(args):
    from campaign.studies.random_designs import scene_space

    scene = Scene.from_yaml(args.scene)
    if args.preset:
        from campaign.studies.accuracy import with_preset

        scene = with_preset(scene, args.preset)
    if not 1 <= args.count <= 1_000_000:
        raise InputError("--count", "must be between 1 and 1000000")
    if not (math.isfinite(args.deadline) and 0 < args.deadline <= 3600):
        raise InputError("--deadline", "must be a number of seconds in (0, 3600]")
    if not 0 <= args.slowest <= 1000:
        raise InputError("--slowest", "must be between 0 and 1000")
    kinds = tuple(k.strip() for k in args.kinds.split(",") if k.strip())
    unknown = [k for k in kinds if k not in KINDS]
    if not kinds or unknown:
        raise InputError("--kinds", f"must list families of {', '.join(KINDS)}, got {args.kinds!r}")
    return scene, scene_space(scene), kinds


def _shown(path):
    try:
        rel = os.path.relpath(path)
    except ValueError:
        return path
    return path if rel.startswith("..") else rel


def _save_cases(directory, summary, space, seed, scene):
    import yaml

    from campaign.studies.random_designs import draw

    os.makedirs(directory, exist_ok=True)
    for r in summary["slowest"] + summary["problems"]:
        design = draw(space, r["kind"], seed, r["index"], anchor=scene.input_point)
        name = os.path.join(directory, f"{r['kind']}-{r['index']}.yaml")
        with open(name, "w", encoding="utf-8") as fh:
            fh.write(f"# ccm-campaign stress seed {seed}: {r['status']} in {r['seconds']:.2f} s\n")
            yaml.safe_dump(design.to_mapping(), fh, default_flow_style=None)
