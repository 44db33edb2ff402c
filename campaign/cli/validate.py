"""``ccm-campaign validate CONFIG.yaml``: check a campaign without running it.

Reads the campaign, every scene and target file and the chain settings
exactly as ``run`` would, and builds each chain's design space and initial
design. Prints one line naming the field and the file of the first problem
(exit code 2), or a short description of the campaign (exit code 0).
"""

from __future__ import annotations

import argparse
import os
import sys


def build_parser():
    p = argparse.ArgumentParser(prog="ccm-campaign validate", description="Check a campaign file.")
    p.add_argument("config", help="campaign YAML file")
    p.add_argument("--steps", type=int, metavar="N", help="check with this step budget")
    return p


def main(argv=None):
    """Entry point; returns the exit code."""
    from solver.inputs.errors import InputError

    args = build_parser().parse_args(argv)
    try:
        config, settings = check(args.config, args.steps)
    except InputError as err:
        print(f"ccm-campaign: {err}", file=sys.stderr)
        return 2
    chains = config.data["chains"]
    print(
        f"{config.source}: valid. {len(config.chain_specs())} chains "
        f"({len(chains['scenes'])} scene(s) x {len(chains['targets'])} target(s) x {chains['replicas']} replica(s)), "
        f"{config.steps} steps each, evaluator {config.evaluator}, store {config.output}"
    )
    for path, space in zip(chains["scenes"], settings.spaces):
        print(f"  {path}: {space.n_masks} masks, box {tuple(round(v, 3) for v in space.box)} mm")
    return 0


def check(path, steps=None):
    """Validate everything ``run`` would; returns (config, ChainSettings)."""
    from campaign.service.config import chain_settings, load_config
    from campaign.service.evaluator import build_evaluator

    config = load_config(path)
    if steps is not None:
        config = config.with_steps(steps)
    if os.path.isdir(config.output):
        from solver.inputs.errors import InputError

        raise InputError("output", f"{config.output} is a directory, not a store file", config.source)
    settings = chain_settings(config)  # scenes, targets, design spaces, initial designs
    build_evaluator(config)  # as the workers will
    return config, settings
