"""Stopping rules and the restart policy of a hill-climber chain.

Rules look at a chain's state only (no clock, no files), so a chain stops at the
same step however many candidates are in flight. A rule needs these attributes
of the state:

* ``step`` -- consumed steps (step 0, the initial design, included);
* ``best_objective`` -- lowest scored objective so far (+inf if none);
* ``steps_since_improvement`` -- consumed steps after the last accepted one.

Rules combine with ``|`` (stop when any fires).
"""

from __future__ import annotations

import math

import numpy as np

from solver.inputs.errors import InputError

#: Second entropy word of restart draws, which keeps them apart from the
#: mutation streams SeedSequence(seed, spawn_key=(chain, step)).
RESTART_ENTROPY_TAG = 0x52535452  # "RSTR"


class StoppingRule:
    """Base class: ``done(state) -> bool``, ``reason`` (str), ``why(state) -> str | None``."""

    #: Largest number of consumed steps this rule allows (None: no limit); the chain
    #: never proposes steps at or beyond it.
    step_limit = None

    reason = ""

    def done(self, state):
        raise NotImplementedError

    def why(self, state):
        """``reason`` if the rule fires for ``state``, else None."""
        return self.reason if self.done(state) else None

    def __or__(self, other):
        return AnyOf(self, other)


class StepBudget(StoppingRule):
    """Stop after ``n`` consumed steps (step 0, the initial design, counts as one)."""

    def __init__(self, n):
        if isinstance(n, bool) or int(n) != n or n < 1:
            raise ValueError(f"step budget must be a positive integer, got {n!r}")
        self.n = int(n)
        self.step_limit = self.n
        self.reason = f"step budget of {self.n} steps reached"

    def done(self, state):
        return state.step >= self.n

    def __repr__(self):
        return f"StepBudget({self.n})"


class StallPatience(StoppingRule):
    """Stop after ``m`` consecutive consumed steps without an accepted candidate."""

    def __init__(self, m):
        if isinstance(m, bool) or int(m) != m or m < 1:
            raise ValueError(f"stall patience must be a positive integer, got {m!r}")
        self.m = int(m)
        self.reason = f"no improvement in {self.m} steps"

    def done(self, state):
        return state.steps_since_improvement >= self.m

    def __repr__(self):
        return f"StallPatience({self.m})"


class TargetObjective(StoppingRule):
    """Stop once the best scored objective is at or below ``value``."""

    def __init__(self, value):
        if not math.isfinite(value):
            raise ValueError(f"target objective must be finite, got {value!r}")
        self.value = float(value)
        self.reason = f"objective reached the target {self.value:g}"

    def done(self, state):
        return state.best_objective <= self.value

    def __repr__(self):
        return f"TargetObjective({self.value!r})"


class AnyOf(StoppingRule):
    """Stop when any of ``rules`` fires; ``why`` gives the first rule's reason."""

    def __init__(self, *rules):
        flat = []
        for r in rules:
            flat.extend(r.rules if isinstance(r, AnyOf) else [r])
        self.rules = tuple(flat)
        limits = [r.step_limit for r in self.rules if r.step_limit is not None]
        self.step_limit = min(limits) if limits else None
        self.reason = " or ".join(r.reason for r in self.rules)

    def done(self, state):
        return any(r.done(state) for r in self.rules)

    def why(self, state):
        for r in self.rules:
            if r.done(state):
                return r.reason
        return None

    def __repr__(self):
        return " | ".join(map(repr, self.rules))


def stopping_from_mapping(data, source=None, field="stopping"):
    """Rules from config ``{steps: n, stall: m, target: v}``; ``steps`` is required.

    Returns
    -------
    StoppingRule
        ``StepBudget(n)``, or-ed with ``StallPatience(m)`` / ``TargetObjective(v)``
        when given.
    """
    if not isinstance(data, dict):
        raise InputError(field, "must be a mapping with at least 'steps'", source)
    unknown = sorted(set(map(str, data)) - {"steps", "stall", "target"})
    if unknown:
        raise InputError(f"{field}.{unknown[0]}", "unknown key (allowed: steps, stall, target)", source)
    if "steps" not in data:
        raise InputError(f"{field}.steps", "missing (step budget per chain)", source)
    rule = StepBudget(_positive_int(data["steps"], f"{field}.steps", source))
    if data.get("stall") is not None:
        rule = rule | StallPatience(_positive_int(data["stall"], f"{field}.stall", source))
    if data.get("target") is not None:
        v = data["target"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"{field}.target", f"must be a finite number, got {v!r}", source)
        rule = rule | TargetObjective(v)
    return rule


class RestartPolicy:
    """Restart chains that find nothing meaningful within ``after`` steps.

    An *epoch* starts at step 0 with the initial design and at every restart with
    a re-drawn design, whose unmutated evaluation is the epoch's first step (its
    *anchor*). The epoch has found something meaningful when the current
    objective is finite and at most (1 - ``min_improvement``) times the anchor's
    objective (+inf if the anchor was rejected, so then any scored candidate is
    meaningful). When an epoch has consumed ``after`` steps without that, and
    fewer than ``max_restarts`` restarts happened, the chain restarts from
    :meth:`draw`.

    Parameters
    ----------
    after : int
        M, steps per epoch (anchor included) before the check.
    min_improvement : float
        Relative improvement over the anchor that counts as meaningful, in [0, 1).
        0 means "any scored design" (restart only chains that never converge).
    max_restarts : int
        Restarts allowed per chain.
    jitter, radius_scale, load_scale
        Passed to :meth:`DesignSpace.perturbed_design`.
    """

    def __init__(self, after, min_improvement=0.05, max_restarts=5, jitter=0.25,
                 radius_scale=(0.5, 1.0), load_scale=(0.5, 1.5)):
        if isinstance(after, bool) or int(after) != after or after < 1:
            raise ValueError(f"restart 'after' must be a positive integer, got {after!r}")
        if not 0.0 <= min_improvement < 1.0:
            raise ValueError(f"min_improvement must be in [0, 1), got {min_improvement!r}")
        self.after = int(after)
        self.min_improvement = float(min_improvement)
        self.max_restarts = int(max_restarts)
        self.jitter = float(jitter)
        self.radius_scale = tuple(map(float, radius_scale))
        self.load_scale = tuple(map(float, load_scale))

    @classmethod
    def from_mapping(cls, data, source=None, field="restart"):
        """From config ``{after: M, min_improvement: 0.05, max_restarts: 5, jitter: 0.25}``;
        ``None`` or ``false`` gives None (no restarts)."""
        if data is None or data is False:
            return None
        if not isinstance(data, dict):
            raise InputError(field, "must be a mapping or false", source)
        allowed = {"after", "min_improvement", "max_restarts", "jitter"}
        unknown = sorted(set(map(str, data)) - allowed)
        if unknown:
            raise InputError(f"{field}.{unknown[0]}", f"unknown key (allowed: {', '.join(sorted(allowed))})", source)
        if "after" not in data:
            raise InputError(f"{field}.after", "missing (steps per epoch before a restart)", source)
        kw = {"after": _positive_int(data["after"], f"{field}.after", source)}
        if "max_restarts" in data:
            v = data["max_restarts"]
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise InputError(f"{field}.max_restarts", f"must be an integer >= 0, got {v!r}", source)
            kw["max_restarts"] = v
        for key, hi in (("min_improvement", 1.0), ("jitter", 10.0)):
            if key in data:
                v = data[key]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < hi:
                    raise InputError(f"{field}.{key}", f"must be a number in [0, {hi}), got {v!r}", source)
                kw[key] = float(v)
        return cls(**kw)

    def meaningful(self, state):
        """The current epoch has found something meaningful (see class docstring)."""
        c = state.current_objective
        return math.isfinite(c) and c <= (1.0 - self.min_improvement) * state.epoch_anchor_objective

    def should_restart(self, state):
        """Restart now? Checked by the chain after each consumed step."""
        return (
            state.restarts < self.max_restarts
            and state.step - state.epoch_start >= self.after
            and not self.meaningful(state)
        )

    def draw(self, base, space, campaign_seed, chain_id, restart_index):
        """Re-drawn design for restart number ``restart_index`` (1, 2, ...).

        A pure function of (campaign seed, chain id, restart index) and ``base``.
        """
        seq = np.random.SeedSequence([campaign_seed, RESTART_ENTROPY_TAG], spawn_key=(chain_id, restart_index))
        rng = np.random.Generator(np.random.PCG64(seq))
        return space.perturbed_design(base, rng, self.jitter, self.radius_scale, self.load_scale)

    def __repr__(self):
        return (f"RestartPolicy(after={self.after}, min_improvement={self.min_improvement}, "
                f"max_restarts={self.max_restarts})")


def _positive_int(v, field, source):
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise InputError(field, f"must be a positive integer, got {v!r}", source)
    return v
