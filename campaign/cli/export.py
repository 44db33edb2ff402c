"""``ccm-campaign export STORE --chain ID``: a chain's best design for fabrication and cross-checks.

Writes into ``--out DIR`` (default ``.``):

* ``chainNNN-outline.svg`` and ``chainNNN-outline.dxf``: the smoothed outline
  as closed polylines in mm, discs on their own layer (laser cutting, 3D printing);
* ``chainNNN-design.yaml`` and ``chainNNN-scene.yaml``: the design (masks and
  load) and the scene text the campaign used, so that
  ``ccm-campaign evaluate chainNNN-scene.yaml --design chainNNN-design.yaml``
  reproduces the stored path;
* ``chainNNN.pvd`` with ``chainNNN/level_000.vtu`` ...: the displacement history as a
  ParaView time series, one step per converged load level (chains that finished:
  their best design was re-analysed).

Without ``--chain`` the chain with the lowest best objective is exported.
"""

from __future__ import annotations

import argparse
import math
import sys

from campaign.cli.args import parse
from campaign.report.export import KINDS, ExportError, export_chain


def build_parser():
    p = argparse.ArgumentParser(prog="ccm-campaign export", description=__doc__.split("\n\n")[0])
    p.add_argument("store", help="campaign store (.h5)")
    p.add_argument("--chain", type=int, metavar="ID", help="chain to export (default: the best one)")
    p.add_argument("--out", default=".", metavar="DIR", help="output directory (default: the current one)")
    p.add_argument("--only", metavar="KINDS", help=f"comma-separated subset of {','.join(KINDS)} (default: all "
                                                   "that the chain has)")
    p.add_argument("--prefix", help="file name prefix (default chainNNN)")
    p.add_argument("--min-hole", type=float, default=0.0, metavar="MM2",
                   help="leave holes smaller than this area (mm^2) out of the SVG and DXF (default: keep all)")
    p.add_argument("--without-dead", action="store_true",
                   help="leave pieces that carry nothing (held only by a support, never touched) out of the "
                        "SVG and DXF")
    p.add_argument("--min-feature", type=float, metavar="MM",
                   help="process minimum (mm) the fabrication check holds the design to")
    return p


def main(argv=None):
    """Entry point; returns the exit code (2 for a bad store, chain or option)."""
    args, code = parse(build_parser(), argv)
    if args is None:
        return code
    from campaign.cli.report import _read
    from campaign.report.summary import campaign_summary, detail_status, find_chain

    kinds, explicit = _kinds(args.only)
    if kinds is None:
        print(f"ccm-campaign export: --only: unknown kind in {args.only!r} (allowed: {', '.join(KINDS)})",
              file=sys.stderr)
        return 2
    if args.min_feature is not None and not (args.min_feature > 0 and math.isfinite(args.min_feature)):
        print("ccm-campaign export: --min-feature: must be a positive number of mm", file=sys.stderr)
        return 2
    state = _read(args.store)
    if state is None:
        return 2
    chain_id = args.chain
    if chain_id is None:
        chain_id = campaign_summary(state)["best_chain"]
        if chain_id is None:
            print("ccm-campaign export: no chain of this store has a best design yet", file=sys.stderr)
            return 2
    try:
        rec = find_chain(state, chain_id)
        if not explicit and detail_status(rec) != "current":
            kinds = [k for k in kinds if k != "vtu"]
            print(f"chain {chain_id} has not finished: no ParaView time series (its best design has not been "
                  "re-analysed)",
                  file=sys.stderr)
        written = export_chain(state, chain_id, args.out, kinds, args.prefix, args.store, args.min_hole,
                               args.without_dead)
    except (KeyError, ExportError) as err:
        print(f"ccm-campaign export: {err.args[0]}", file=sys.stderr)
        return 2
    for kind, path in written.items():
        print(f"{kind:7s}{path}")
    if "svg" in written or "dxf" in written:
        _note_small_holes(state, chain_id, args.min_hole)
    _print_fabrication(state, chain_id, args)
    if "design" in written and "scene" in written:
        print(f"re-check: ccm-campaign evaluate {written['scene']} --design {written['design']}"
              f" --compare-store {args.store} --chain {chain_id}")
    return 0


#: Holes smaller than this (mm^2) are pointed out: about a laser's kerf squared.
SMALL_HOLE_MM2 = 0.05


def _note_small_holes(state, chain_id, min_hole):
    from campaign.report.export import chain_outline, small_holes

    outline = chain_outline(state, chain_id)
    dropped = len(small_holes(outline, min_hole)) if min_hole > 0 else 0
    kept = len(small_holes(outline, max(SMALL_HOLE_MM2, min_hole))) - dropped
    if dropped:
        print(f"left out {dropped} hole(s) smaller than {min_hole:g} mm^2 (filled with material: a small change to the analysed part)")
    if kept:
        print(f"note: {kept} hole(s) smaller than {SMALL_HOLE_MM2:g} mm^2 (smoothed single cells, about a kerf wide) "
              "are in the outline; --min-hole leaves them out")


def _print_fabrication(state, chain_id, args):
    """The fabrication check of the exported design (what was analysed; dead pieces named)."""
    from campaign.report.fabrication import fabrication_text
    from campaign.report.summary import ChainContext, best_fabrication, chain_summary, find_chain

    context = ChainContext(state, args.min_feature)
    rec = find_chain(state, chain_id)
    check = best_fabrication(rec, context)
    if check is None:
        return
    dropped = chain_summary(rec, context)["dropped_discs"]
    text = fabrication_text(check, dropped, markup=False)
    if args.without_dead and check["roles"].get("dead"):
        text += f" (the {check['roles']['dead']} dead piece(s) are not in the outline)"
    print(f"fabrication check: {text}")


def _kinds(text):
    """(kinds, explicitly chosen) from ``--only``; (None, True) when a kind is unknown."""
    if not text:
        return list(KINDS), False
    kinds = [k.strip() for k in text.split(",") if k.strip()]
    if not kinds or any(k not in KINDS for k in kinds):
        return None, True
    return kinds, True


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
