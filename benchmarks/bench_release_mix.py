"""Time two builds of the solver on the same campaign mix, interleaved.

    python benchmarks/bench_release_mix.py MIX.json --tree release=/path/to/old --tree new=.
        [--python release=/path/to/old/.venv/bin/python] [--json OUT.json]

``MIX.json`` is written by ``ccm-campaign bench --from-store STORE --save-mix MIX.json``.
Each tree gets one worker process that imports ``solver`` from that tree only
(``PYTHONPATH=tree``, run from the tree) and compiles its kernels first. The parent
then hands the designs out one at a time, alternating which build goes first
(A B, B A, ...), so a shared, loaded machine slows both builds alike. Each worker
reports per design the status, the CPU and wall time of ``solver.analyze`` and the
path; the parent prints per build the evaluations per CPU-second, the time by status,
and where the statuses or paths differ (largest path difference in mm).

Only the public ``solver`` API (``Scene.from_mapping``, ``Design``, ``analyze``) and
PyYAML are used (the scene texts of a mix are valid YAML), which every build since the
first release provides whatever its module layout.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np

WORKER = r"""
import json, sys, time
import numpy as np
import yaml
from solver import Design, Scene, analyze
mix = json.load(open(sys.argv[1]))
scenes = [Scene.from_mapping(yaml.safe_load(t), source=s).with_changes(**mix.get("overrides", {}))
          for s, t in mix["scenes"]]
for sc in scenes:
    analyze(sc, Design(np.zeros((0, 5)), 1.0))
    analyze(sc, Design(np.array([[0.5 * (sc.mesh.bounds[0] + sc.mesh.bounds[2]),
                                   0.5 * (sc.mesh.bounds[1] + sc.mesh.bounds[3]),
                                   2.0 * sc.cell_radius, 1.0, 0.5]]), 1.0))
print(json.dumps({"ready": True}), flush=True)
for line in sys.stdin:
    i = int(line)
    d = mix["designs"][i]
    design = Design(np.asarray(d["masks"], float).reshape(-1, 5), float(d["load"]))
    w, c = time.perf_counter(), time.process_time()
    r = analyze(scenes[d["scene"]], design)
    c, w = time.process_time() - c, time.perf_counter() - w
    print(json.dumps({"i": i, "status": r.status.value, "cpu_s": c, "wall_s": w,
                      "iterations": int(r.newton_iterations), "factorizations": int(r.factorizations),
                      "contact": bool(any(np.any(lv.active) for lv in r.contact)
                                      or any(lv.pairs for lv in getattr(r, "self_contact", []))),
                      "path": np.asarray(r.path, float).tolist()}), flush=True)
"""


def start(name, tree, python, mix_path):
    env = dict(os.environ, PYTHONPATH=os.path.abspath(tree), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
               MKL_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    proc = subprocess.Popen([python, "-c", WORKER, os.path.abspath(mix_path)], cwd=os.path.abspath(tree),
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    ready = json.loads(proc.stdout.readline())
    assert ready.get("ready"), f"worker {name} did not start"
    return proc


def ask(proc, i):
    proc.stdin.write(f"{i}\n")
    proc.stdin.flush()
    return json.loads(proc.stdout.readline())


def compare(rows_a, rows_b):
    """Status changes and the largest path difference (mm) where both converged."""
    changed, worst = [], 0.0
    for a, b in zip(rows_a, rows_b):
        if a["status"] != b["status"]:
            changed.append((a["i"], a["status"], b["status"]))
        elif a["status"] == "converged":
            pa, pb = np.asarray(a["path"]), np.asarray(b["path"])
            if pa.shape != pb.shape:
                changed.append((a["i"], f"{len(pa)} path points", f"{len(pb)} path points"))
            else:
                worst = max(worst, float(np.max(np.abs(pa - pb))))
    return changed, worst


def summary(rows):
    cpu = np.array([r["cpu_s"] for r in rows])
    failed = {"not_converged", "contact_chattering", "contact_not_converged", "inverted_element",
              "singular_system", "non_finite", "timeout", "internal_error"}
    by = {}
    for s in sorted({r["status"] for r in rows}):
        v = np.array([r["cpu_s"] for r in rows if r["status"] == s])
        by[s] = {"n": int(len(v)), "median_s": float(np.median(v)), "p90_s": float(np.percentile(v, 90)),
                 "mean_s": float(v.mean()), "share": float(v.sum() / cpu.sum())}
    return {"designs": len(rows), "cpu_s": float(cpu.sum()),
            "wall_s": float(sum(r["wall_s"] for r in rows)),
            "evaluations_per_cpu_s": float(len(rows) / cpu.sum()),
            "failed_share": float(sum(r["cpu_s"] for r in rows if r["status"] in failed) / cpu.sum()),
            "converged": int(sum(r["status"] == "converged" for r in rows)),
            "paper_chain_hours": float(40_000 * cpu.mean() / 3600.0), "by_status": by}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mix")
    p.add_argument("--tree", action="append", required=True, metavar="NAME=PATH")
    p.add_argument("--python", action="append", default=[], metavar="NAME=EXE")
    p.add_argument("--limit", type=int, help="first N designs only")
    p.add_argument("--json", metavar="OUT", help="write every row and the summary to OUT")
    p.add_argument("--rows", metavar="FILE", help="append every row to FILE as it is measured (JSON lines)")
    args = p.parse_args(argv)
    trees = dict(t.split("=", 1) for t in args.tree)
    if len(trees) != 2:
        p.error("exactly two --tree NAME=PATH")
    pythons = dict(t.split("=", 1) for t in args.python)
    names = list(trees)
    with open(args.mix, encoding="utf-8") as fh:
        n = len(json.load(fh)["designs"])
    n = n if args.limit is None else min(n, args.limit)
    procs = {k: start(k, trees[k], pythons.get(k, sys.executable), args.mix) for k in names}
    rows = {k: [] for k in names}
    for i in range(n):
        order = names if i % 2 == 0 else names[::-1]
        for k in order:
            rows[k].append(ask(procs[k], i))
            if args.rows:
                with open(args.rows, "a", encoding="utf-8") as fh:
                    fh.write(json.dumps({"build": k, **rows[k][-1]}) + "\n")
    for proc in procs.values():
        proc.stdin.close()
        proc.wait()
    out = {k: summary(rows[k]) for k in names}
    changed, worst = compare(rows[names[0]], rows[names[1]])
    a, b = (out[k]["evaluations_per_cpu_s"] for k in names)
    touching = [i for i in range(n) if any(rows[k][i].get("contact") for k in names)]
    ca, cb = (sum(rows[k][i]["cpu_s"] for i in touching) for k in names)
    out["comparison"] = {"speedup": b / a, "status_changes": changed, "max_path_difference_mm": worst,
                         "contact_designs": len(touching), "contact_cpu_ratio": cb / ca if ca > 0 else None}
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"summary": out, "rows": rows}, fh)
    for k in names:
        s = out[k]
        print(f"{k}: {s['designs']} designs, {s['cpu_s']:.1f} CPU-s, {s['evaluations_per_cpu_s']:.2f} "
              f"evaluations/CPU-s, failed {100 * s['failed_share']:.1f} % of the time, {s['converged']} "
              f"converged, paper chain {s['paper_chain_hours']:.2f} h")
        for status, r in s["by_status"].items():
            print(f"    {status:22s} n={r['n']:5d} median {r['median_s']:.3f} s  p90 {r['p90_s']:.3f} s  "
                  f"mean {r['mean_s']:.3f} s  share {100 * r['share']:.1f} %")
    print(f"speed-up {names[1]} / {names[0]}: {b / a:.2f}x evaluations per CPU-second; "
          f"{len(changed)} status changes; largest path difference {worst:.3g} mm")
    if touching:
        print(f"designs in contact (discs or self-contact, either build): {len(touching)}; CPU {names[1]} / "
              f"{names[0]} on them: {cb / ca:.3f}")
    for i, sa, sb in changed[:20]:
        print(f"    design {i}: {sa} -> {sb}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
