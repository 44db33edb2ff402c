"""One full Newton iteration on the solid 25 x 25 region: ours against scikit-fem, like for like.

    pip install -e '.[bench]' && python benchmarks/bench_skfem.py [SCENE] [--repeat 15]

A full Newton iteration is: assemble the residual and the tangent at a deformed state,
factorise the tangent, solve. Ours runs on the scene's fully solid honeycomb (no mask,
unaffected cells kept) at its fidelity (MVC hexagons, the scene's quadrature); the
reference is an independent scikit-fem assembly of the same neo-Hookean law on P1
triangles over the same rectangle, with about the same number of unknowns, solved by
SuperLU (ours with the ordering of the design's pattern computed once, as in an
analysis; scikit-fem's matrix factorised by ``splu`` with its default ordering). Both start from the same kind of state: the first Newton
update at 20 % of a 200 N load at the input port (scikit-fem: the same load on the
nearest node). The two are timed alternately, ``--repeat`` times each, in CPU time,
and the medians are printed with ours split into assembly and linear solve.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_SCENE = os.path.join(HERE, "..", "configs", "scenes", "paper2016.yaml")


def ours(scene):
    """A callable doing one full Newton iteration of the solid region, and its unknowns."""
    from solver import Design
    from solver.geometry.continuum import build_continuum
    from solver.geometry.elements import build_element_geometry
    from solver.mechanics.assembly import dof_layout
    from solver.mechanics.linsolve import factorize
    from solver.mechanics.material import lame
    from solver.mechanics.newton import System, evaluate

    solid = scene.with_changes(smoothing={"remove_unaffected_cells": False})
    continuum, _ = build_continuum(solid, Design(np.zeros((0, 5)), 200.0).masks)
    geometry = build_element_geometry(continuum.nodes, continuum.cells, scene.fidelity.quadrature,
                                      scene.fidelity.gradient_correction)
    mu, lam = lame(scene.E, scene.nu)
    layout = dof_layout(continuum.cells, continuum.fixed)
    f_ext = np.zeros(layout.ndof)
    f_ext[2 * continuum.input_node: 2 * continuum.input_node + 2] = 200.0 * np.asarray(scene.input_direction)
    timings = dict.fromkeys(("assembly", "linear_solve", "contact"), 0.0)
    system = System(layout, geometry.dNdX, geometry.weights * scene.thickness, mu, lam, True, f_ext,
                    continuum.nodes, None, timings)
    u = np.zeros(layout.ndof)
    first = factorize(layout.matrix(evaluate(system, u, 0.2, None).data), True)
    u[layout.free] = first.solve(-evaluate(system, u, 0.2, None).residual)
    ordering = first.ordering  # as in an analysis: the pattern's ordering is computed once
    split = {}

    def iteration():
        t0 = time.process_time()
        current = evaluate(system, u, 0.2, None)
        t1 = time.process_time()
        du = factorize(layout.matrix(current.data), True, ordering).solve(-current.residual)
        t2 = time.process_time()
        split.setdefault("assembly", []).append(t1 - t0)
        split.setdefault("linear_solve", []).append(t2 - t1)
        return du

    return iteration, layout.nfree, split


def skfem_iteration(scene, unknowns):
    """The scikit-fem twin: P1 neo-Hookean on a structured triangle mesh of the same box."""
    from scipy.sparse.linalg import splu
    from skfem import Basis, BilinearForm, ElementTriP1, ElementVector, LinearForm, MeshTri, condense
    from skfem.helpers import ddot, det, grad, identity, inv, mul, transpose

    from solver.mechanics.material import lame

    mu, lam = lame(scene.E, scene.nu)
    x0, y0, x1, y1 = scene.mesh.bounds
    ratio = (x1 - x0) / (y1 - y0)
    ny = max(2, int(round(np.sqrt(unknowns / 2.0 / ratio))))
    nx = max(2, int(round(unknowns / 2.0 / ny)))
    mesh = MeshTri.init_tensor(np.linspace(x0, x1, nx), np.linspace(y0, y1, ny))
    basis = Basis(mesh, ElementVector(ElementTriP1()))

    def kinematics(w):
        F = identity(w["u"].grad) + grad(w["u"])
        J = det(F)
        return F, np.log(J), transpose(inv(F))

    @LinearForm
    def residual(v, w):
        F, lnJ, FinvT = kinematics(w)
        P = mu * F + (lam * lnJ - mu) * FinvT
        return ddot(P, grad(v))

    @BilinearForm
    def tangent(du, v, w):
        F, lnJ, FinvT = kinematics(w)
        dF, dV = grad(du), grad(v)
        return (mu * ddot(dF, dV) + lam * ddot(FinvT, dF) * ddot(FinvT, dV)
                - (lam * lnJ - mu) * ddot(mul(FinvT, mul(transpose(dF), FinvT)), dV))

    fixed = basis.get_dofs(lambda x: (x[0] < x0 + 1e-9) | (x[0] > x1 - 1e-9)).all()
    free = np.setdiff1d(np.arange(basis.N), fixed)
    node = int(np.argmin(np.hypot(mesh.p[0] - 0.5 * (x0 + x1), mesh.p[1] - y0)))
    f_ext = np.zeros(basis.N)
    f_ext[basis.nodal_dofs[0, node]] = 0.2 * 200.0
    u = np.zeros(basis.N)

    def one(u):
        field = basis.interpolate(u)
        r = residual.assemble(basis, u=field) - f_ext
        K = tangent.assemble(basis, u=field)
        A = K[free][:, free].tocsc()
        du = np.zeros_like(u)
        du[free] = splu(A).solve(-r[free])
        return du

    u = u + one(u)
    return (lambda: one(u)), len(free)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scene", nargs="?", default=DEFAULT_SCENE)
    p.add_argument("--repeat", type=int, default=15)
    args = p.parse_args(argv)
    from solver import Scene

    scene = Scene.from_yaml(args.scene)
    mine, n_mine, split = ours(scene)
    theirs, n_theirs = skfem_iteration(scene, n_mine)
    times = {"ours": [], "scikit-fem": []}
    mine(), theirs()  # warm up (compilation, caches)
    split.clear()
    for _ in range(args.repeat):
        for name, f in (("ours", mine), ("scikit-fem", theirs)):
            t0 = time.process_time()
            f()
            times[name].append(time.process_time() - t0)
    a, b = np.median(times["ours"]), np.median(times["scikit-fem"])
    asm, sol = np.median(split["assembly"]), np.median(split["linear_solve"])
    print(f"full Newton iteration (assemble residual + tangent, factorise, solve), CPU time, median of "
          f"{args.repeat}, interleaved:")
    print(f"  ours ({scene.name}, solid, {n_mine} unknowns, quadrature {scene.fidelity.quadrature}): "
          f"{1e3 * a:.2f} ms = assembly {1e3 * asm:.2f} ms + linear solve {1e3 * sol:.2f} ms "
          f"(iteration / linear solve {a / sol:.2f})")
    print(f"  scikit-fem P1 neo-Hookean ({n_theirs} unknowns): {1e3 * b:.2f} ms")
    print(f"  scikit-fem / ours: {b / a:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
