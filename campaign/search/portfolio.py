"""A deterministic portfolio policy over the chains of a campaign.

The paper advises stopping and restarting runs that do not reach a meaningful
design quickly (its section 8). A campaign runs several chains per target, so it can
do this itself: at fixed **checkpoints** (every ``every`` consumed steps) the chains
of one group (same scene and target) are compared by their best objective, and the
``replace`` worst of them continue from the group's best design (a *migration*)
instead of their own current design.

Why this keeps every rank count on the same trajectory: a chain is *held* at its
next checkpoint c (it proposes no step >= c) until the decision for c is taken,
and the decision is taken only when every chain of the group has consumed exactly
c steps (or is done). It reads only consumed outcomes (each chain's best objective
and design after step c - 1), sorted with the chain id as tie-break, so the
decision is a pure function of the chains' trajectories up to c, which are
themselves independent of how many workers ran them (docs/synthesis.md section 5).

This module knows nothing of MPI or the clock; the scheduler calls
:meth:`Portfolio.attach` once and :meth:`Portfolio.advance` after telling outcomes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from solver.inputs.errors import InputError


@dataclass(frozen=True)
class Migration:
    """One decision: chain ``chain_id`` continues from ``donor``'s best design at ``checkpoint``.

    Attributes
    ----------
    chain_id, donor, checkpoint : int
    objective : float
        The donor's best objective, which becomes the chain's current objective.
    """

    chain_id: int
    donor: int
    checkpoint: int
    objective: float


def standing(chain):
    """What a chain is ranked by: the lower of its own best and its current objective (which
    is below its best only after a migration, until it improves on it)."""
    return min(chain.best_objective, chain.current_objective)


def offered(chain):
    """(design, objective, terms) a donor gives: the design of its :func:`standing`."""
    if chain.current_objective < chain.best_objective:
        return chain.current_design, chain.current_objective, chain.current_terms
    return chain.best_design, chain.best_objective, chain.best_terms


class Portfolio:
    """Replace the worst chains of each group by the group's best at fixed checkpoints.

    Parameters
    ----------
    every : int
        Checkpoint interval in consumed steps (checkpoints at every, 2 every, ...).
    replace : int
        How many of the worst chains of a group migrate at a checkpoint (never the best).
    min_gap : float
        A chain migrates only if its best objective exceeds the group's best by more
        than this fraction of it (0: any worse chain).
    """

    def __init__(self, every, replace=1, min_gap=0.0):
        if isinstance(every, bool) or int(every) != every or every < 1:
            raise ValueError(f"portfolio 'every' must be a positive integer, got {every!r}")
        if isinstance(replace, bool) or int(replace) != replace or replace < 1:
            raise ValueError(f"portfolio 'replace' must be a positive integer, got {replace!r}")
        if not (math.isfinite(min_gap) and min_gap >= 0):
            raise ValueError(f"portfolio 'min_gap' must be a number >= 0, got {min_gap!r}")
        self.every, self.replace, self.min_gap = int(every), int(replace), float(min_gap)

    @classmethod
    def from_mapping(cls, data, source=None, field="portfolio"):
        """From config ``{every: 100, replace: 1, min_gap: 0.0}``; None or false: no portfolio."""
        if data is None or data is False:
            return None
        if not isinstance(data, dict):
            raise InputError(field, "must be a mapping or false", source)
        allowed = {"every", "replace", "min_gap"}
        unknown = sorted(set(map(str, data)) - allowed)
        if unknown:
            raise InputError(f"{field}.{unknown[0]}", f"unknown key (allowed: {', '.join(sorted(allowed))})", source)
        if "every" not in data:
            raise InputError(f"{field}.every", "missing (steps between checkpoints)", source)
        kw = {}
        for key in ("every", "replace"):
            if key in data:
                v = data[key]
                if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                    raise InputError(f"{field}.{key}", f"must be a positive integer, got {v!r}", source)
                kw[key] = v
        if "min_gap" in data:
            v = data["min_gap"]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise InputError(f"{field}.min_gap", f"must be a number >= 0, got {v!r}", source)
            kw["min_gap"] = float(v)
        return cls(**kw)

    def next_checkpoint(self, decided):
        """The checkpoint after ``decided`` (the last one decided, 0 for none)."""
        return (decided // self.every + 1) * self.every

    def attach(self, chains):
        """Hold every chain at its next undecided checkpoint."""
        for chain in chains:
            chain.hold = self.next_checkpoint(chain.portfolio_checkpoint)

    def decide(self, checkpoint, chains):
        """Migrations of one group at ``checkpoint`` (pure: reads the chains' best only).

        Parameters
        ----------
        checkpoint : int
        chains : list of HillClimberChain
            The chains of one group, each held at ``checkpoint`` (or done).

        Returns
        -------
        list of Migration
        """
        # A chain that migrated before stands where it continues from (its current objective,
        # the donor's best then), not at its own older best.
        ranked = sorted(chains, key=lambda c: (standing(c), c.chain_id))
        if len(ranked) < 2 or not math.isfinite(standing(ranked[0])):
            return []
        donor = ranked[0]
        limit = standing(donor) + self.min_gap * abs(standing(donor))
        out = []
        for chain in reversed(ranked[1:]):
            if len(out) == self.replace:
                break
            if not chain.done and standing(chain) > limit:
                out.append(Migration(chain.chain_id, donor.chain_id, checkpoint, standing(donor)))
        return out

    def advance(self, groups):
        """Take every decision that is due; returns the migrations applied.

        Parameters
        ----------
        groups : list of list of HillClimberChain
            The chains of each group (same scene and target).
        """
        applied = []
        for chains in groups:
            while True:
                live = [c for c in chains if not c.done]
                if not live:
                    break
                checkpoint = min(c.hold for c in live)
                if any(c.step < checkpoint for c in live):
                    break  # not every chain of the group has consumed `checkpoint` steps yet
                donors = {c.chain_id: c for c in chains}
                for m in self.decide(checkpoint, chains):
                    donors[m.chain_id].adopt(*offered(donors[m.donor]), m)
                    applied.append(m)
                for c in live:
                    c.portfolio_checkpoint = checkpoint
                    c.hold = self.next_checkpoint(checkpoint)
        return applied

    def __repr__(self):
        return f"Portfolio(every={self.every}, replace={self.replace}, min_gap={self.min_gap})"


class PortfolioGroups:
    """A portfolio bound to the chains of a campaign, grouped by (scene, target).

    Parameters
    ----------
    portfolio : Portfolio
    chains : list of (key, HillClimberChain)
        ``key`` identifies the group, e.g. ``(scene, target)``.
    """

    def __init__(self, portfolio, chains):
        self.portfolio = portfolio
        groups = {}
        for key, chain in chains:
            groups.setdefault(key, []).append(chain)
        self.groups = [sorted(g, key=lambda c: c.chain_id) for _, g in sorted(groups.items())]
        portfolio.attach([c for g in self.groups for c in g])

    def advance(self):
        """Take the decisions that are due (see :meth:`Portfolio.advance`)."""
        return self.portfolio.advance(self.groups)

