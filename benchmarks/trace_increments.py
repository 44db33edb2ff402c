"""Trace every increment of the designs of a campaign mix: accepted levels and failures.

    python benchmarks/trace_increments.py MIX.json OUT.jsonl [--failed | --converged-every K]
        [--replay P K ...]

``MIX.json`` is written by ``ccm-campaign bench --from-store STORE --save-mix MIX.json``.
Per design one JSON line: status, reason, CPU time, nominal load steps, Newton iterations
and, in order, one event per increment tried: ``["ok", level, target, iterations so far,
|du| (mm)]`` for an accepted one, ``["retry", level, target, iterations]`` when the
strategy retries it with another step, ``["fail", level, target, iterations, status,
reason]`` for a failure (no wall-clock deadline, the scene's budgets as configured; pass
``--limits JSON`` to change them). ``--replay P K`` reads OUT.jsonl files instead and
replays on them a budget that was measured and not adopted (docs/performance.md,
"Failing fast"): at most K Newton iterations of failed increments since the last
accepted level at least P of a nominal step below the current one
(``--every-iteration``: of all increments). It prints the
largest count any converged design reached at a failure and the share of the failing
designs' iterations the budget would have saved (a budget only ends an analysis
sooner, so the replay is exact up to the increments that the path control retries,
which the trace records as accepted), and the current stiffness of the failing
designs' last accepted increment: (load step / |du|) relative to the first
increment's, which falls towards 0 at a limit point under load control.
"""

from __future__ import annotations

import argparse
import bisect
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import solver.stepping.contact_stepping as contact_stepping  # noqa: E402
import solver.stepping.loop as stepping  # noqa: E402
from campaign.studies.campaign_mix import FAILED, Mix  # noqa: E402
from solver import analyze  # noqa: E402
from solver.mechanics.newton import IncrementFailed  # noqa: E402

EVENTS = []


def _instrument(cls):
    """Record the outcome of each increment of a stepping strategy class in EVENTS."""
    solve, review = cls.solve, cls.review

    def failed(run, level, target, failure):
        EVENTS.append(["fail", level, target, run.counter[0], failure.status.value, failure.reason])

    def traced_solve(self, run, u, level, guess, target, factors):
        try:
            return solve(self, run, u, level, guess, target, factors)
        except IncrementFailed as failure:
            failed(run, level, target, failure)
            raise

    def traced_review(self, run, u, u_new, level, target, step):
        try:
            retry = review(self, run, u, u_new, level, target, step)
        except IncrementFailed as failure:
            failed(run, level, target, failure)
            raise
        if retry is None:
            EVENTS.append(["ok", level, target, run.counter[0], float(np.linalg.norm(u_new - u))])
        else:
            EVENTS.append(["retry", level, target, run.counter[0]])
        return retry

    cls.solve, cls.review = traced_solve, traced_review


def trace(args):
    for cls in (stepping.NewtonOnly, contact_stepping.ContactStepping):
        _instrument(cls)
    mix = Mix.load(args.mix)
    designs = mix.analysed(args.failed, args.converged_every)
    scenes = [sc.with_changes(limits=json.loads(args.limits)) if args.limits else sc for sc in mix.scene_objects()]
    with open(args.out, "w", encoding="utf-8") as out:
        for d in designs:
            EVENTS.clear()
            cpu = time.process_time()
            result = analyze(scenes[d.scene], d.design, deadline=1e9)
            out.write(json.dumps({
                "chain": d.chain, "step": d.step, "recorded": d.status, "status": result.status.value,
                "reason": result.reason, "cpu_s": time.process_time() - cpu,
                "load_steps": scenes[d.scene].fidelity.load_steps,
                "iterations": int(result.newton_iterations), "events": list(EVENTS)}) + "\n")
            out.flush()
    return 0


def counts_at_failures(record, window, every_iteration=False):
    """Per failure: (Newton iterations of failed increments, or of all increments with
    ``every_iteration``, since the last accepted level ``window`` steps below, Newton
    iterations so far)."""
    factors, spent, out = [0.0], [0], []
    wasted = previous = 0
    for event in record["events"]:
        if every_iteration:
            wasted = event[3]
        if event[0] == "ok":
            factors.append(event[2])
            spent.append(wasted)
        elif event[0] == "fail":
            wasted += 0 if every_iteration else event[3] - previous
            k = bisect.bisect_right(factors, factors[-1] - window / record["load_steps"] + 1e-12) - 1
            out.append((wasted - (spent[k] if k >= 0 else 0), event[3]))
        previous = event[3]
    return out


def current_stiffness(record):
    """Load step / |du| of each accepted increment, relative to the first one's."""
    k = [(e[2] - e[1]) / max(e[4], 1e-30) for e in record["events"] if e[0] == "ok"]
    return [x / k[0] for x in k] if k else []


def replay(args):
    records = [json.loads(line) for name in args.mix_or_traces for line in open(name, encoding="utf-8")]
    converged = [r for r in records if r["status"] == "converged"]
    failing = [r for r in records if r["status"] in FAILED]
    window, budget = args.replay
    every = args.every_iteration
    worst = max((c for r in converged for c, _ in counts_at_failures(r, window, every)), default=0)
    total = sum(r["iterations"] for r in failing)
    saved = sum(r["iterations"] - next((it for c, it in counts_at_failures(r, window, every) if c > budget),
                                     r["iterations"])
                for r in failing)
    stiffness = sorted(s[-1] for s in map(current_stiffness, failing) if s)
    print(f"{len(converged)} converged, {len(failing)} failing designs; window {window:g} of a step, "
          f"budget {budget:g}: converged designs reach at most {worst} iterations at a failure; "
          f"the budget would save {100 * saved / max(total, 1):.1f} % of the failing designs' {total} iterations")
    if stiffness:
        print(f"current stiffness of the failing designs' last accepted increment: min {stiffness[0]:.2f}, "
              f"median {stiffness[len(stiffness) // 2]:.2f}")
    return 0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[1])
    parser.add_argument("mix_or_traces", nargs="+", help="MIX.json OUT.jsonl, or with --replay the traces")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--failed", action="store_true", help="the designs recorded as failed")
    which.add_argument("--converged-every", type=int, default=None, metavar="K")
    parser.add_argument("--limits", help="JSON mapping of limits applied to the mix's scenes")
    parser.add_argument("--replay", nargs=2, type=float, metavar=("P", "K"))
    parser.add_argument("--every-iteration", action="store_true",
                        help="with --replay: count the iterations of all increments, not only failed ones")
    args = parser.parse_args(argv)
    if args.replay:
        return replay(args)
    if len(args.mix_or_traces) != 2:
        parser.error("expected MIX.json OUT.jsonl")
    args.mix, args.out = args.mix_or_traces
    return trace(args)


if __name__ == "__main__":
    sys.exit(main())
