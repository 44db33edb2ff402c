"""Path resolution: refine load increments where the traced output path turns.

The objective resamples the traced polyline by arc length, so every load level is a
corner of the curve it sees. :class:`TurnControl` keeps the angle between successive
chords of the output port's path (its turn at a level) within ``fidelity.turn_tol``:

* **review**: a converged increment whose chord turns from the previous one by more
  than the tolerance is redone shorter, down to ``min_step`` (the turn rate per load
  fraction is estimated from the measured angle over the two chords' mid-points, and
  the retry aims at 90 % of the tolerance). The first chord is compared with the
  initial tangent, with half the tolerance (a chord's direction is that of the curve
  about its middle).
* **next step**: after an accepted level the next increment is capped so that the
  predicted turn at the new level stays within the tolerance (most increments then
  need no retry).
* A level where the contact active set changed (an onset or a lift-off, located by
  the contact strategy) is a genuine kink of the mechanism: its turn is not refined.

Everything is decided from the converged states and counted increments, never from
time; retries count towards the analysis' increment cap like cut-backs.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..mechanics.linsolve import SingularSystem, factorize
from ..mechanics.newton import evaluate

#: A retry aims at this fraction of the turn tolerance (a margin for the estimate).
AIM = 0.9
#: Chords shorter than this (mm) have no direction worth controlling.
MIN_CHORD = 1e-9


@dataclass
class TurnControl:
    """Turn-angle control of the traced path for one analysis.

    Attributes
    ----------
    node : int
        Traced node (the output port).
    tol : float
        Largest turn between successive chords (rad).
    min_step : float
        Shortest increment (load fraction) refinement asks for.
    tangent : ndarray (2,) or None
        Initial direction of the path (from the tangent stiffness at rest).
    """

    node: int
    tol: float
    min_step: float
    tangent: np.ndarray = None

    @classmethod
    def for_scene(cls, scene, node):
        """The control the scene's fidelity asks for, or None (``turn_tol`` 0: off)."""
        tol = scene.fidelity.turn_tol
        if tol <= 0.0:
            return None
        return cls(node, math.radians(tol), scene.contact.onset_tol / scene.fidelity.load_steps)

    def begin(self, system, symmetric=True):
        """Initial tangent of the traced path: K(0) du = f_ext at rest.

        The factor is handed to Newton (``system.factor``), whose first iteration of
        the first increment needs the same matrix, so it costs no extra factorisation.
        """
        u0 = np.zeros(system.layout.ndof)
        current = evaluate(system, u0, 1.0, None)
        if not current.admissible:
            return
        t0 = time.perf_counter()
        try:
            factor = factorize(system.layout.matrix(current.data), symmetric)
            du = np.zeros_like(u0)
            du[system.layout.free] = factor.solve(system.f_ext[system.layout.free])
        except SingularSystem:
            return  # Newton will say so; the first chord is then left unchecked
        finally:
            system.timings["linear_solve"] += time.perf_counter() - t0
        system.factorizations += 1
        system.factor = factor
        tangent = du[2 * self.node: 2 * self.node + 2]
        if np.all(np.isfinite(tangent)) and np.linalg.norm(tangent) > 0.0:
            self.tangent = tangent

    def review(self, factors, displacements, u_new, target, kink):
        """Accept (None) or retry with a shorter step the increment to ``target``.

        Parameters
        ----------
        factors, displacements : list
            Converged levels so far and their displacements (ndof,).
        u_new : ndarray (ndof,)
            Converged displacement at ``target``.
        kink : bool
            The active set changed at the last level (its turn is genuine).
        """
        turn = self._turn(factors, displacements, u_new, kink)
        if turn is None:
            return None
        angle, h1, budget = turn
        h2 = target - factors[-1]
        if angle <= budget or h2 <= self.min_step * (1.0 + 1e-9):
            return None
        # Turn ~ rate * (h1 + h2) / 2: aim the retried chord at AIM * budget.
        shorter = (h1 + h2) * AIM * budget / angle - h1
        return float(min(max(shorter, 0.25 * h2, self.min_step), h2))

    def next_step(self, factors, displacements, step, kinks=(False, False)):
        """Cap the next increment (``step`` is what the stepping would take) so that the
        turn predicted at the level just accepted stays within the tolerance.

        ``kinks``: the active set changed at (the level before the last, the last level).
        After a kink the path starts afresh: nothing is predicted.
        """
        if len(factors) < 2 or kinks[1]:
            return step
        turn = self._turn(factors[:-1], displacements[:-1], displacements[-1], kinks[0])
        if turn is None:
            return step
        angle, h1, _ = turn
        h2 = factors[-1] - factors[-2]
        if angle <= 0.0:
            return step
        rate = angle / (0.5 * (h1 + h2)) if h1 > 0.0 else 2.0 * angle / h2  # turn per load fraction
        # Next turn ~ rate * (h2 + h3) / 2 <= AIM * tol, and the new chord's own turn
        # rate * h3 too (else a long chord after a short one leaves the turn after it
        # beyond reach of a retry).
        cap = min(2.0 * AIM * self.tol / rate - h2, AIM * self.tol / rate)
        return float(min(step, max(cap, self.min_step)))

    def _turn(self, factors, displacements, u_new, kink):
        """(angle between the last chord and the new one, last chord's load span, budget), or
        None when there is nothing to control."""
        node = slice(2 * self.node, 2 * self.node + 2)
        new = u_new[node] - displacements[-1][node]
        if len(factors) >= 2:
            if kink:
                return None
            last, h1, budget = displacements[-1][node] - displacements[-2][node], factors[-1] - factors[-2], self.tol
        elif self.tangent is not None:
            last, h1, budget = self.tangent, 0.0, 0.5 * self.tol
        else:
            return None
        if np.linalg.norm(new) <= MIN_CHORD or np.linalg.norm(last) <= MIN_CHORD:
            return None
        cross = last[0] * new[1] - last[1] * new[0]
        return abs(math.atan2(cross, float(last @ new))), h1, budget
