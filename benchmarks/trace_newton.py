"""Trace every Newton solve of the designs of a campaign mix.

    python benchmarks/trace_newton.py MIX.json OUT.jsonl [--failed | --converged-every K]

``MIX.json`` is written by ``ccm-campaign bench --from-store STORE --save-mix MIX.json``.
Per design (``--failed``: those recorded as failed; ``--converged-every K``: every K-th
recorded as converged) one JSON line: the status, reason, CPU time and counted work of
the analysis (no wall-clock deadline) and, per Newton solve, the load factor, the
outcome (``ok`` or the failure's reason), the factorisations and the residual norm at
the start and after every iteration (N), with the line-search step lengths. This is the
data the defaults of ``limits.newton_stall`` and ``limits.max_stalled_failures`` were
chosen from (docs/performance.md, "Failing fast").
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import solver.mechanics.newton as newton_module  # noqa: E402
import solver.stepping.loop as stepping_module  # noqa: E402
from campaign.studies.campaign_mix import Mix  # noqa: E402
from solver import analyze  # noqa: E402


class Tracer:
    """Wraps ``newton`` and its line search to record each solve."""

    def __init__(self):
        self.calls = []
        self._newton, self._line_search = newton_module.newton, newton_module._line_search

    def install(self):
        stepping_module.newton = self.newton
        newton_module._line_search = self.line_search

    def newton(self, system, u, load_factor, *args, **kwargs):
        record = {"load_factor": load_factor, "norms": [], "steps": []}
        self.calls.append(record)
        before = system.factorizations
        try:
            result = self._newton(system, u, load_factor, *args, **kwargs)
            record["outcome"] = "ok"
            return result
        except newton_module.IncrementFailed as failure:
            record["outcome"] = failure.reason
            raise
        finally:
            record["factorizations"] = system.factorizations - before

    def line_search(self, system, u, du, current, *args, **kwargs):
        record = self.calls[-1]
        if not record["norms"]:
            record["norms"].append(float(np.linalg.norm(current.residual)))
        result = self._line_search(system, u, du, current, *args, **kwargs)
        record["norms"].append(float(np.linalg.norm(result[1].residual)))
        record["steps"].append(float(result[2]))
        return result


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[1])
    parser.add_argument("mix")
    parser.add_argument("out")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--failed", action="store_true", help="the designs recorded as failed")
    which.add_argument("--converged-every", type=int, default=None, metavar="K")
    args = parser.parse_args(argv)
    mix = Mix.load(args.mix)
    designs = mix.analysed(args.failed, args.converged_every)
    scenes = mix.scene_objects()
    tracer = Tracer()
    tracer.install()
    with open(args.out, "w", encoding="utf-8") as out:
        for d in designs:
            tracer.calls = []
            cpu = time.process_time()
            result = analyze(scenes[d.scene], d.design, deadline=1e9)
            out.write(json.dumps({
                "chain": d.chain, "step": d.step, "recorded": d.status, "status": result.status.value,
                "reason": result.reason, "cpu_s": time.process_time() - cpu,
                "iterations": int(result.newton_iterations), "factorizations": int(result.factorizations),
                "work": dict(result.work), "calls": tracer.calls}) + "\n")
            out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
