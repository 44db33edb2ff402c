"""``ccm-campaign accuracy [SCENE] [--json] [--figures DIR]``: what accuracy costs in time.

Analyses a fixed, seeded set of feasible designs (some with active contact) at many
fidelity settings and prints, for each, the time per analysis and the error against
a converged reference: path error, objective error, and agreement of the ranking of
designs (Kendall tau, parent-mutant pair agreement). ``--figures`` draws the Pareto
front; ``--docs`` writes the tables and the plot into a Markdown page. See
``campaign/studies/accuracy.py`` and ``docs/accuracy.md``.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time

from solver import InputError, Scene

from campaign.cli.args import PROJECT_ROOT, parse

ROOT = PROJECT_ROOT
DEFAULT_SCENE = os.path.join(ROOT, "configs", "scenes", "paper2016.yaml")
DEFAULT_TARGETS = os.path.join(ROOT, "configs", "targets")
#: Groups of settings of the sweep (``--groups``).
SETTING_GROUPS = ("quadrature", "load_steps", "turn", "newton", "contact", "smoothing", "grid")


def build_parser():
    parser = argparse.ArgumentParser(prog="ccm-campaign accuracy", description=__doc__.split("\n\n")[1])
    parser.add_argument("scene", nargs="?", default=DEFAULT_SCENE, help="scene YAML (default: paper2016)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--figures", metavar="DIR", help="draw the Pareto front as DIR/accuracy_pareto.png")
    parser.add_argument("--docs", metavar="FILE", help="write the tables (and figures) into FILE")
    parser.add_argument("--targets", default=DEFAULT_TARGETS, metavar="DIR",
                        help="directory of target YAML files for the objective (default: configs/targets)")
    parser.add_argument("--seed", type=int, default=2016, help="seed of the designs (default 2016)")
    parser.add_argument("--parents", default="4,4,4", metavar="M,S,D",
                        help="parents from the mutation, sparse and discs families (default 4,4,4; "
                             "each gets one mutant)")
    parser.add_argument("--mesh", default="1,2,3", metavar="K,...",
                        help="mesh refinement levels, the last is the reference; 'none' to skip (default 1,2,3)")
    parser.add_argument("--robustness", type=int, default=2000, metavar="N",
                        help="also require each preset to converge on the designs of the first N stress draws "
                             "that reach the FE stage (default 2000; 0 to skip)")
    parser.add_argument("--quick", action="store_true", help="three settings only (a smoke test)")
    parser.add_argument("--groups", metavar="G,...",
                        help="sweep only these setting groups (a reduced study), e.g. load_steps,turn,grid; "
                             f"one of {', '.join(SETTING_GROUPS)}")
    parser.add_argument("--from-json", metavar="FILE",
                        help="re-render a report saved with --json (front and presets by the current rules) "
                             "instead of measuring")
    parser.add_argument("--save", metavar="FILE",
                        help="write the report as JSON to FILE after the sweep and again after the robustness "
                             "stage (resume the stage with --from-json FILE)")
    parser.add_argument("--continuum", nargs="+", metavar="DESIGN",
                        help="instead of the sweep, the study against the continuum on these design YAML files "
                             "(campaign/studies/continuum.py): a Richardson reference from quadratic triangles "
                             "at fidelity.subcell 1-3, with and without contact")
    parser.add_argument("--rest-overlap", choices=("void", "drop"),
                        help="contact.rest_overlap for --continuum (a campaign's evaluation.rest_overlap)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return parser


def main(argv=None):
    parser = build_parser()
    args, code = parse(parser, argv)
    if args is None:
        return code
    try:
        scene, space, targets, parents, levels, groups = _checked(args)
    except InputError as err:
        print(f"ccm-campaign accuracy: {err}", file=sys.stderr)
        return 2
    from solver import Design, analyze

    from campaign.studies import accuracy

    if args.continuum:
        return _continuum(args, scene, targets, argv)
    if args.from_json:
        report = _saved_report(args.from_json, scene)
        if report is None:
            return 2
    else:
        analyze(scene, Design(space.initial_design().masks, 1.0))  # compile the kernels outside the timings
        start = time.perf_counter()

        def progress(message):
            if not args.quiet:
                print(f"accuracy [{time.perf_counter() - start:6.0f} s] {message}", file=sys.stderr)

        report = accuracy.run_study(scene, space, targets, args.seed, args.quick, levels, progress, parents, groups)
        shown = argv if argv is not None else sys.argv[1:]
        report["command"] = ("ccm-campaign accuracy " + " ".join(_quoted(a) for a in shown)).strip()
    if args.save:
        _save(report, args.save)
    if args.robustness and report["rows"]:
        samples = accuracy.robustness_designs(scene, space, args.robustness)
        accuracy.robust_presets(report, scene, samples, None if args.quiet else
                                (lambda m: print(f"accuracy {m}", file=sys.stderr)))
        if args.save:
            _save(report, args.save)
    if len(report["designs"]) == 0:
        print(f"ccm-campaign accuracy: no feasible design of {scene.name} found", file=sys.stderr)
        return 1
    figures = accuracy.save_figures(report, args.figures) if args.figures else []
    if args.json:
        print(json.dumps(report, indent=1, default=_plain))
    else:
        print(accuracy.markdown_report(report))
    if args.docs:
        shown = [os.path.relpath(p, os.path.dirname(os.path.abspath(args.docs))) for p in figures]
        accuracy.write_doc_section(args.docs, "accuracy",
                                   accuracy.markdown_report(report, shown, report.get("command", "")))
    return 0


def _continuum(args, scene, targets, argv):
    """``--continuum``: the study against the continuum (campaign/studies/continuum.py)."""
    from solver import Design

    from campaign.studies import accuracy, continuum

    try:
        designs = [Design.from_yaml(path) for path in args.continuum]
    except InputError as err:
        print(f"ccm-campaign accuracy: --continuum: {err}", file=sys.stderr)
        return 2
    if args.rest_overlap:
        scene = scene.with_changes(contact={"rest_overlap": args.rest_overlap})
    labels = [os.path.splitext(os.path.basename(p))[0] for p in args.continuum]
    start = time.perf_counter()

    def progress(message):
        if not args.quiet:
            print(f"continuum [{time.perf_counter() - start:6.0f} s] {message}", file=sys.stderr)

    report = continuum.run_continuum_study(scene, designs, labels, targets, progress=progress)
    shown = argv if argv is not None else sys.argv[1:]
    report["command"] = ("ccm-campaign accuracy " + " ".join(_quoted(a) for a in shown)).strip()
    report["wall_s"] = time.perf_counter() - start
    if args.save:
        _save(report, args.save)
    if args.json:
        print(json.dumps(report, indent=1, default=_plain))
    else:
        print(continuum.markdown_continuum(report))
    if args.docs:
        accuracy.write_doc_section(args.docs, "continuum", continuum.markdown_continuum(report, report["command"]))
    return 0


def _checked(args):
    from campaign.studies.random_designs import scene_space
    from campaign.search.targets import TargetPath

    scene = Scene.from_yaml(args.scene)
    paths = sorted(glob.glob(os.path.join(args.targets, "*.yaml")))
    if not paths:
        raise InputError("--targets", f"no target YAML files in {args.targets}")
    targets = [TargetPath.from_yaml(p) for p in paths]
    try:
        parents = tuple(int(v) for v in args.parents.split(","))
    except ValueError:
        parents = ()
    if not 0 <= args.robustness <= 1_000_000:
        raise InputError("--robustness", f"must be between 0 and 1000000, got {args.robustness}")
    if len(parents) != 3 or not all(0 <= p <= 100 for p in parents) or sum(parents) < 1:
        raise InputError("--parents", f"must be three counts M,S,D in 0..100, not all zero, got {args.parents!r}")
    if args.mesh.strip().lower() == "none":
        levels = ()
    else:
        try:
            levels = tuple(int(v) for v in args.mesh.split(","))
        except ValueError:
            levels = (0,)
        if not levels or not all(1 <= k <= 8 for k in levels) or list(levels) != sorted(set(levels)):
            raise InputError("--mesh", f"must be increasing levels in 1..8 or 'none', got {args.mesh!r}")
    if args.save and not os.path.isdir(os.path.dirname(os.path.abspath(args.save))):
        raise InputError("--save", f"no such directory for {args.save!r}")
    groups = None
    if args.groups is not None:
        groups = {g.strip() for g in args.groups.split(",")}
        unknown = sorted(groups - set(SETTING_GROUPS))
        if unknown or not groups:
            raise InputError("--groups", f"unknown group(s) {', '.join(unknown) or '(none)'}; "
                                         f"one or more of {', '.join(SETTING_GROUPS)}")
    return scene, scene_space(scene), targets, parents, levels, groups


def _saved_report(path, scene):
    from dataclasses import asdict

    from campaign.studies import accuracy

    try:
        with open(path, encoding="utf-8") as fh:
            report = json.load(fh)
        report.setdefault("base_fidelity", asdict(scene.fidelity))
        return accuracy.finish_report(report)
    except (OSError, ValueError, KeyError, TypeError) as err:
        print(f"ccm-campaign accuracy: --from-json: {path}: not a saved report ({type(err).__name__}: {err})"
              .replace("\n", " "), file=sys.stderr)
        return None


def _save(report, path):
    """Write ``report`` to ``path`` whole or not at all (a temporary file renamed)."""
    tmp = f"{path}.tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(report, fh, indent=1, default=_plain)
    os.replace(tmp, path)


def _plain(value):
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _quoted(arg):
    return f"'{arg}'" if any(c.isspace() for c in arg) else arg
