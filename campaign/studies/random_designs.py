"""Seeded random designs for the accuracy study, the stress sweep and the tests.

Families (``KINDS``), each a distribution over designs of a :class:`DesignSpace`:

* ``"mutation"``: 1 to ``MUTATION_STEPS`` successive mutations (the campaign's own
  operator, :func:`campaign.search.mutation.mutate`) of ``space.initial_design()``: the
  neighbourhood a hill climber explores in its first steps.
* ``"uniform"``: every variable uniform within its bounds, s = 1 with probability
  1/2. Taken literally; with the paper's 80 masks of radius up to 6 mm nearly every
  draw leaves the ports disconnected, which is itself a case the solver must handle.
* ``"sparse"``: uniform positions, f and load, but each design first draws a radius
  cap c ~ U(r_min, r_max) and a disc probability q ~ U(0, 1/2), then r ~ U(r_min, c)
  and s ~ Bernoulli(q): random topologies over the whole range of volume fractions.
* ``"discs"``: contact-rich designs. The initial design's radii are redrawn in
  U(1.25, 1.45) cell radii (a compliant start), then 1 or 2 of the 4 masks nearest
  the input port move by up to half a cell sideways and up to 0.8 cell upwards,
  grow to r ~ U(1.6, 2.1) and hold discs of f ~ U(0.4, f_max); load
  +-U(60 %, 100 %) of the bound. The input region then swings into the discs for
  about one draw in five on the paper scene (the rest are infeasible, "disc
  penetrates material at rest", or never touch).

Draw ``index`` of family ``kind`` under ``seed`` uses its own generator
``default_rng([seed, code(kind), index])``, so every draw is reproducible on its
own and a longer sweep starts with the draws of a shorter one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.inputs.design import Design

from campaign.search.design_space import R, S, X, Y, F
from campaign.search.mutation import MutationSettings, mutate

#: Families in the order a mixed sweep cycles through them.
KINDS = ("mutation", "uniform", "sparse", "discs")
#: Largest number of successive mutations of a "mutation" draw.
MUTATION_STEPS = 5
_CODES = {kind: code for code, kind in enumerate(KINDS)}


@dataclass(frozen=True)
class Sample:
    """One drawn design and how to draw it again.

    Attributes
    ----------
    kind : str
        Family (one of :data:`KINDS`).
    seed, index : int
        ``draw(space, kind, seed, index)`` returns ``design`` again.
    design : Design
    """

    kind: str
    seed: int
    index: int
    design: Design

    @property
    def label(self):
        """Short name, e.g. ``"sparse#12"``."""
        return f"{self.kind}#{self.index}"


def scene_space(scene, overrides=None):
    """The design space of ``scene`` (its ``design_space`` section on its node box)."""
    from campaign.service.config import space_for_scene

    return space_for_scene(scene, overrides or {})


def generator(seed, kind, index):
    """The generator of draw ``index`` of family ``kind`` under ``seed``."""
    return np.random.default_rng([int(seed), _CODES[kind], int(index)])


def draw(space, kind, seed, index, settings=None, anchor=None):
    """Draw ``index`` of family ``kind`` (see the module docstring).

    Parameters
    ----------
    space : DesignSpace
    kind : str
        One of :data:`KINDS`.
    seed, index : int
    settings : MutationSettings, optional
        Mutation operator of the ``"mutation"`` family (default settings).
    anchor : array_like, optional
        Point (mm) the ``"discs"`` family builds around, normally the input port.

    Returns
    -------
    Design
        Within the bounds of ``space``.
    """
    if kind not in _CODES:
        raise ValueError(f"unknown design family {kind!r} (one of {', '.join(KINDS)})")
    rng = generator(seed, kind, index)
    if kind == "mutation":
        return mutation_design(space, rng, settings=settings)
    if kind == "uniform":
        return uniform_design(space, rng)
    if kind == "sparse":
        return sparse_design(space, rng)
    return disc_design(space, rng, anchor)


def mutation_design(space, rng, base=None, max_steps=MUTATION_STEPS, settings=None):
    """``k ~ U{1..max_steps}`` successive mutations of ``base`` (default: the initial design)."""
    design = space.initial_design() if base is None else base
    settings = MutationSettings() if settings is None else settings
    for _ in range(int(rng.integers(1, max_steps + 1))):
        design = mutate(design, space, rng, settings)
    return design


def uniform_design(space, rng, n_masks=None):
    """Every variable uniform within its bounds; s = 1 with probability 1/2."""
    m = space.n_masks if n_masks is None else int(n_masks)
    lo, hi = space.column_bounds
    masks = rng.uniform(lo, hi, size=(m, 5))  # (m, 5)
    masks[:, S] = rng.random(m) < 0.5
    return space.clip(Design(masks, rng.uniform(*space.load)))


def sparse_design(space, rng, n_masks=None):
    """Uniform design with a per-design radius cap and disc probability (module docstring)."""
    m = space.n_masks if n_masks is None else int(n_masks)
    lo, hi = space.column_bounds
    cap = rng.uniform(*space.radius)
    disc_probability = rng.uniform(0.0, 0.5)
    masks = rng.uniform(lo, hi, size=(m, 5))  # (m, 5)
    masks[:, R] = rng.uniform(space.radius[0], cap, size=m)
    masks[:, S] = rng.random(m) < disc_probability
    return space.clip(Design(masks, rng.uniform(*space.load)))


def disc_design(space, rng, anchor=None, cell_radius=1.0):
    """Contact-rich design next to ``anchor`` (default: the middle of the box's
    lower edge, where the paper scene's input port is); see the module docstring."""
    x0, x1, y0, _ = space.box
    anchor = np.array([(x0 + x1) / 2.0, y0] if anchor is None else anchor, dtype=float)
    a = cell_radius
    masks = np.array(space.initial_design().masks)  # (m, 5)
    masks[:, R] = rng.uniform(1.25 * a, 1.45 * a, size=len(masks))
    near = np.argsort(np.linalg.norm(masks[:, [X, Y]] - anchor, axis=1))[:4]
    chosen = rng.choice(near, size=int(rng.integers(1, 3)), replace=False)
    n = len(chosen)
    masks[chosen, X] += rng.uniform(-0.5 * a, 0.5 * a, size=n)
    masks[chosen, Y] += rng.uniform(0.0, 0.8 * a, size=n)
    masks[chosen, R] = rng.uniform(1.6 * a, 2.1 * a, size=n)
    masks[chosen, S] = 1.0
    masks[chosen, F] = rng.uniform(min(0.4, space.factor[1]), space.factor[1], size=n)
    bound = max(abs(space.load[0]), abs(space.load[1]))
    load = (1.0 if rng.random() < 0.5 else -1.0) * rng.uniform(0.6, 1.0) * bound
    return space.clip(Design(masks, load))


def samples(space, count, seed, kinds=KINDS, start=0, anchor=None):
    """``count`` draws cycling through ``kinds``: draw i is index i // len(kinds) of
    family ``kinds[i % len(kinds)]``, for i = start .. start + count - 1."""
    kinds = tuple(kinds)
    out = []
    for i in range(start, start + count):
        kind, index = kinds[i % len(kinds)], i // len(kinds)
        out.append(Sample(kind, int(seed), index, draw(space, kind, seed, index, anchor=anchor)))
    return out


def mutants(space, parent, seed, count, settings=None, max_draws=200):
    """``count`` single mutations of ``parent``, each different from it.

    Draw j uses ``default_rng([seed, j])``; draws that select nothing (or clip back
    to the parent) are skipped, at most ``max_draws`` in all.
    """
    out = []
    v0 = np.append(parent.masks.ravel(), parent.load)
    for j in range(max_draws):
        child = mutate(parent, space, np.random.default_rng([int(seed), j]), settings)
        if not np.array_equal(np.append(child.masks.ravel(), child.load), v0):
            out.append(child)
            if len(out) == count:
                break
    return out


def feasible_samples(scene, space, count, seed, kinds=KINDS, accept=None, max_draws=2000, deadline=10.0):
    """The first ``count`` draws of :func:`samples` whose analysis ``accept`` s.

    Parameters
    ----------
    scene : Scene
    space : DesignSpace
    count, seed : int
    kinds : sequence of str
    accept : callable, optional
        ``accept(result) -> bool``; default: the analysis converged.
    max_draws : int
        Give up after this many draws.
    deadline : float
        Wall-clock budget of each analysis (s).

    Returns
    -------
    list of (Sample, Result)
        Possibly fewer than ``count`` when ``max_draws`` ran out.
    """
    from solver import analyze

    accept = (lambda result: result.ok) if accept is None else accept
    found = []
    for i in range(max_draws):
        sample = samples(space, 1, seed, kinds, start=i, anchor=scene.input_point)[0]
        result = analyze(scene, sample.design, deadline=deadline)
        if accept(result):
            found.append((sample, result))
            if len(found) == count:
                break
    return found
