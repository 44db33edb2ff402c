"""``ccm-campaign report STORE``: what a campaign store holds.

``--digest`` prints the hash of everything deterministic (equal for serial,
MPI, pool and interrupted-then-resumed runs of the same campaign); ``--json``
the summary as JSON; otherwise a campaign summary and one row per chain.
Reading never disturbs a running campaign: the store file is only ever
replaced whole, never written in place.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from .evaluator import OK


def build_parser():
    p = argparse.ArgumentParser(prog="ccm-campaign report", description="Summarise a campaign store.")
    p.add_argument("store", help="campaign store (.h5)")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--digest", action="store_true", help="print the deterministic digest only")
    out.add_argument("--json", action="store_true", help="print the summary as JSON")
    return p


def main(argv=None):
    """Entry point; returns the exit code (2 if the store cannot be read)."""
    from .store import HDF5Store, StoreError

    args = build_parser().parse_args(argv)
    store = HDF5Store(args.store)
    if not store.exists():
        print(f"ccm-campaign: {args.store}: no such store", file=sys.stderr)
        return 2
    try:
        state = store.read()
    except StoreError as err:
        print(f"ccm-campaign: {err}", file=sys.stderr)
        return 2
    if args.digest:
        from .digest import digest

        print(digest(state))
    elif args.json:
        print(json.dumps(summary(state), indent=2, default=_json_default))
    else:
        print_summary(summary(state))
    return 0


def summary(state):
    """Campaign and per-chain figures as plain data."""
    meta, cols = state.meta, state.evaluations.columns
    statuses = {}
    for s in cols["status"]:
        statuses[s] = statuses.get(s, 0) + 1
    scenes = [p for p, _ in state.inputs["scenes"]]
    targets = [p for p, _ in state.inputs["targets"]]
    elapsed = float(meta.get("elapsed_s", 0.0))
    return {
        "name": meta.get("name", ""),
        "status": meta.get("status", ""),
        "message": meta.get("message", ""),
        "evaluator": meta.get("evaluator", ""),
        "runs": len(meta.get("runs", [])),
        "last_run": (meta.get("runs") or [{}])[-1],
        "evaluations": len(state.evaluations),
        "wall_time_s": elapsed,
        "evaluations_per_s": len(state.evaluations) / elapsed if elapsed > 0 else 0.0,
        "status_counts": statuses,
        "reproducible": meta.get("reproducible", True),
        "physics_sha256": meta.get("physics_sha256", ""),
        "chains": [_chain_summary(rec, scenes, targets) for rec in state.chains],
    }


def _chain_summary(rec, scenes, targets):
    counts = {}
    for status in rec.history.get("status", ()):
        counts[status] = counts.get(status, 0) + 1
    best = rec.best or {}
    return {
        "id": rec.chain_id,
        "scene": _stem(scenes[rec.scene]),
        "target": _stem(targets[rec.target]),
        "replica": rec.replica,
        "steps": rec.steps,
        "budget": rec.budget,
        "done": rec.done,
        "stop_reason": rec.stop_reason,
        "initial_objective": rec.history["objective"][0] if rec.steps else math.nan,
        "best_objective": best.get("objective", math.nan),
        "best_step": best.get("step", -1),
        "terms": best.get("terms", {}),
        "load": best.get("load", math.nan),
        "status_counts": counts,
    }


def _stem(path):
    import os

    return os.path.splitext(os.path.basename(path))[0]


def _json_default(obj):
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(type(obj).__name__)


def print_summary(s, stream=None):
    """The summary as tables (rich; plain text when not on a terminal)."""
    from rich.console import Console
    from rich.table import Table

    stream = stream or sys.stdout
    # rich wraps to 80 columns off a terminal; logs and pipes deserve full rows
    console = Console(file=stream, width=None if getattr(stream, "isatty", lambda: False)() else 140)
    state = s["status"] if s["status"] != "running" else "running (or interrupted without a final checkpoint)"
    console.print(f"[bold]{s['name']}[/bold]: {state}" + (f" — {s['message']}" if s["message"] else ""))
    counts = ", ".join(f"{k} {v}" for k, v in sorted(s["status_counts"].items()))
    run = s["last_run"]
    console.print(
        f"{s['evaluations']} evaluations in {s['wall_time_s']:.1f} s ({s['evaluations_per_s']:.2f}/s), "
        f"{s['runs']} run(s), last on {run.get('transport', '?')} with {run.get('workers', '?')} worker(s); "
        f"evaluator {s['evaluator']}; statuses: {counts or '-'}"
    )
    if s["status"] in ("interrupted", "aborted", "running"):
        console.print("This campaign is not finished: continue it with [bold]--resume[/bold].")
    table = Table(pad_edge=False)
    for name in ("chain", "scene", "target", "rep", "steps", "best", "at step", "load (N)", "failures"):
        table.add_column(name, justify="left" if name in ("scene", "target", "failures") else "right")
    for c in s["chains"]:
        fails = ", ".join(f"{k} {v}" for k, v in sorted(c["status_counts"].items()) if k != OK)
        table.add_row(
            str(c["id"]) + (" ✓" if c["done"] else ""), c["scene"], c["target"], str(c["replica"]),
            f"{c['steps']}/{c['budget']}", _num(c["best_objective"]), str(c["best_step"]),
            _num(c["load"]), fails or "-",
        )
    console.print(table)


def _num(x):
    return f"{x:.6g}" if isinstance(x, (int, float)) and math.isfinite(x) else "-"
