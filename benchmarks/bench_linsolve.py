"""Sparse direct solvers on the tangents a campaign really factorises.

    python benchmarks/bench_linsolve.py MIX.json [--matrices 40] [--friction 0.3] [--repeat 3]

Tangents are recorded from the analyses of the mix (``ccm-campaign bench --save-mix``):
every factorised tangent of the first converged designs that reach contact and of
those that do not, symmetric (frictionless, the paper scene) and, with ``--friction``,
unsymmetric (the same designs with Coulomb friction; only the tangents factorised in
unsymmetric mode, i.e. with friction acting, are kept). Each candidate solver factorises
and solves every matrix, the candidates interleaved matrix by matrix so that the load
of a shared machine falls on all of them alike; the table gives the median time per
factorisation plus one solve and the relative residual.

Candidates: SuperLU as used before (MMD on A^T + A, symmetric mode), SuperLU with
COLAMD, SuperLU on a matrix pre-permuted by the ordering of the design's first
factorisation (``permc_spec="NATURAL"``: the ordering is computed once per design,
as the pattern of a design's tangent never changes), a banded LU after reverse
Cuthill-McKee, MKL PARDISO through ``pypardiso`` (fresh analysis every time, and
re-using its symbolic analysis with numeric-only phases) and QDLDL through ``qdldl``
(fresh, and one solver per design with numeric updates), each of the last two only
when its package is installed.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import scipy.linalg
from scipy.sparse import csc_matrix
from scipy.sparse.csgraph import reverse_cuthill_mckee
from scipy.sparse.linalg import splu


def record_tangents(mix, friction, count):
    """Factorised tangents (CSR) grouped by design: list of (label, symmetric, [matrices])."""
    import solver.mechanics.newton as newton
    from solver import analyze

    scenes = mix.scene_objects()
    if friction:
        scenes = [s.with_changes(effects={"friction": friction}) for s in scenes]
    seen, original = [], newton.factorize

    def recording(matrix, symmetric=True, *rest):
        seen.append((matrix.copy(), symmetric))
        return original(matrix, symmetric, *rest)

    groups = []
    newton.factorize = recording
    try:
        for d in mix.designs:
            if d.status != "converged":
                continue
            seen.clear()
            result = analyze(scenes[d.scene], d.design)
            # With friction only the tangents of sliding or sticking contact are
            # unsymmetric; the others are the frictionless case again.
            kept = [m for m, symmetric in seen if not (friction and symmetric)]
            if result.ok and kept:
                active = bool(result.contact) and any(level.active.any() for level in result.contact)
                groups.append((f"chain {d.chain} step {d.step}{' contact' if active else ''}",
                               not friction, kept))
            if sum(len(g[2]) for g in groups) >= count:
                break
    finally:
        newton.factorize = original
    return groups


def _transposed(matrix):
    return csc_matrix((matrix.data, matrix.indices, matrix.indptr), shape=matrix.shape)


def superlu_today(matrix, rhs, state):
    lu = splu(_transposed(matrix), permc_spec="MMD_AT_PLUS_A", options={"SymmetricMode": True})
    return lu.solve(rhs, trans="T")


def superlu_colamd(matrix, rhs, state):
    return splu(_transposed(matrix), permc_spec="COLAMD").solve(rhs, trans="T")


def superlu_reordered(matrix, rhs, state):
    """``solver.mechanics.linsolve.factorize`` as adopted: the ordering of the design's first tangent
    re-used (NATURAL on the pre-permuted values), with its probe check."""
    from solver.mechanics.linsolve import factorize

    factor = factorize(matrix, True, state.get("ordering"))
    state["ordering"] = factor.ordering
    return factor.solve(rhs)


def superlu_checked(matrix, rhs, state):
    """``solver.mechanics.linsolve.factorize`` without an ordering (MMD every time, probe check)."""
    from solver.mechanics.linsolve import factorize

    return factorize(matrix, True).solve(rhs)


def banded_rcm(matrix, rhs, state):
    if "perm" not in state:
        state["perm"] = reverse_cuthill_mckee(matrix, symmetric_mode=True)
    p = state["perm"]
    a = matrix[p][:, p].tocoo()
    lower = int(np.max(a.row - a.col))
    upper = int(np.max(a.col - a.row))
    ab = np.zeros((lower + upper + 1, a.shape[0]))
    ab[upper + a.row - a.col, a.col] = a.data
    x = np.empty_like(rhs)
    x[p] = scipy.linalg.solve_banded((lower, upper), ab, rhs[p], check_finite=False)
    return x


def pardiso_fresh(matrix, rhs, state):
    import pypardiso

    solver = pypardiso.PyPardisoSolver(mtype=11)
    solver.set_iparm(1, 1)
    x = solver.solve(matrix, rhs)
    solver.free_memory(everything=True)
    return x


def pardiso_reuse(matrix, rhs, state):
    """One PARDISO object per design: analysis once, then numeric factorisation + solve."""
    import pypardiso

    if "solver" not in state:
        state["solver"] = pypardiso.PyPardisoSolver(mtype=11)
        state["solver"].set_phase(11)
        state["solver"]._call_pardiso(matrix, np.zeros_like(rhs))
    solver = state["solver"]
    solver.set_phase(22)
    solver._call_pardiso(matrix, np.zeros_like(rhs))
    solver.set_phase(33)
    return solver._call_pardiso(matrix, rhs)


def qdldl_fresh(matrix, rhs, state):
    import qdldl

    return qdldl.Solver(matrix.tocsc()).solve(rhs)


def qdldl_update(matrix, rhs, state):
    """One QDLDL solver per design: AMD ordering and elimination tree once, then
    numeric LDL^T updates of the same pattern."""
    import qdldl

    if "solver" not in state:
        state["solver"] = qdldl.Solver(matrix.tocsc())
    else:
        state["solver"].update(matrix.tocsc())
    return state["solver"].solve(rhs)


CANDIDATES = {
    "SuperLU MMD(A^T+A) symmetric mode (bare splu)": superlu_today,
    "SuperLU COLAMD": superlu_colamd,
    "SuperLU, ordering once per design + NATURAL": superlu_reordered,
    "  the same without ordering re-use (solver before)": superlu_checked,
    "banded LU after RCM (LAPACK gbsv)": banded_rcm,
    "PARDISO (pypardiso), fresh solver": pardiso_fresh,
    "PARDISO (pypardiso), analysis once per design": pardiso_reuse,
    "QDLDL (qdldl), fresh solver": qdldl_fresh,
    "QDLDL (qdldl), ordering once per design + numeric update": qdldl_update,
}


def _installed(name):
    """Whether the optional package a candidate needs (pypardiso, qdldl) imports."""
    module = "pypardiso" if "PARDISO" in name else "qdldl" if "QDLDL" in name else None
    if module is None:
        return True
    try:
        __import__(module)
    except ImportError:
        return False
    return True


def run(groups, repeat):
    names = [k for k in CANDIDATES if _installed(k)]
    times = {k: [] for k in names}
    errors = {k: [] for k in names}
    for _ in range(repeat):
        for _, _, matrices in groups:
            states = {k: {} for k in names}
            for m in matrices:
                rhs = m @ np.ones(m.shape[0])
                for k in names:
                    t0 = time.process_time()
                    x = CANDIDATES[k](m, rhs, states[k])
                    times[k].append(time.process_time() - t0)
                    errors[k].append(np.linalg.norm(m @ x - rhs) / np.linalg.norm(rhs))
    return {k: (float(np.median(times[k])), float(np.max(errors[k]))) for k in names}


def main(argv=None):
    from campaign.studies.campaign_mix import Mix

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mix")
    p.add_argument("--matrices", type=int, default=40)
    p.add_argument("--friction", type=float, default=0.3)
    p.add_argument("--repeat", type=int, default=2)
    args = p.parse_args(argv)
    mix = Mix.load(args.mix)
    for friction in (0.0, args.friction):
        groups = record_tangents(mix, friction, args.matrices)
        if not groups:
            print(f"friction {friction}: no converged design of the mix to record tangents from")
            continue
        n = sum(len(g[2]) for g in groups)
        size = int(np.median([m.shape[0] for g in groups for m in g[2]]))
        nnz = int(np.median([m.nnz for g in groups for m in g[2]]))
        kind = "symmetric (frictionless)" if friction == 0.0 else f"unsymmetric (friction {friction})"
        print(f"{kind}: {n} tangents of {len(groups)} designs, median {size} unknowns, {nnz} non-zeros; "
              f"CPU ms per factorisation + solve (median), largest relative residual")
        for name, (t, err) in run(groups, args.repeat).items():
            print(f"  {name:48s} {1e3 * t:8.2f} ms   {err:.1e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
