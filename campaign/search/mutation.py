"""The hill climber's mutation operator (Kumar, Sauer, Saxena 2016, section 6.3).

Every variable d of the design vector mutates independently with probability p
to d + sign * c * step_d, sign = +-1 with equal odds and c ~ U(0, 1); the result
is clipped to the design space and s is thresholded at 0.5. Two step-size
conventions are offered (see docs/synthesis.md section 3):

* ``"paper"``: the literal Table 1 value m_max = 6 for every variable;
* ``"scaled"`` (default): a step per variable kind, a fraction of its range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from solver.inputs.errors import InputError

from campaign.search.design_space import DesignSpace

MODES = ("paper", "scaled")
#: Least and largest step scale of the 1/5 success rule (``adapt_window``).
SCALE_BOUNDS = (1.0 / 16.0, 4.0)
#: The success rate the 1/5 rule steers to.
TARGET_SUCCESS = 0.2


def adapted_scale(scale, successes, window):
    """The step scale after a window of ``window`` mutation steps, ``successes`` of them accepted."""
    rate = successes / window
    return float(min(SCALE_BOUNDS[1], max(SCALE_BOUNDS[0], scale * math.exp((rate - TARGET_SUCCESS)
                                                                            / (1.0 - TARGET_SUCCESS)))))


@dataclass(frozen=True)
class MutationSettings:
    """Mutation probability and step sizes.

    Attributes
    ----------
    mode : str
        ``"scaled"`` (default) or ``"paper"``.
    probability : float
        Per-variable mutation probability p (-), paper 0.08.
    m_max : float
        Step of every variable in ``"paper"`` mode (the variable's own unit), paper 6.
    position : float
        ``"scaled"``: step of x (y) as a fraction of the box width (height), 0.25
        (the paper's "25 % of the domain size").
    radius : float
        ``"scaled"``: step of r as a fraction of r_max - r_min, 0.25.
    contact : float
        ``"scaled"``: step of s as a fraction of its range 1, 1.0: a mutated s
        flips with probability 1/4.
    factor : float
        ``"scaled"``: step of f as a fraction of f_max - f_min, 0.5: one move
        can span the whole range from mid-range, and a quarter of the moves (not
        half, as with the full range) clip to a bound.
    load : float
        ``"scaled"``: step of the load as a fraction of F_max - F_min, 0.25
        (1000 N for [-2000, 2000] N).
    adapt_window : int
        0 (default, the paper's fixed steps) or the window W >= 2 of the 1/5
        success rule: after every W mutation steps of an epoch the chain multiplies
        every step (not the probability, nor the flip of s) by
        exp((r - 1/5) / (4/5)), r being the share of them that was accepted, within
        [:data:`SCALE_BOUNDS`] of the configured steps (:meth:`scaled`).
    """

    mode: str = "scaled"
    probability: float = 0.08
    m_max: float = 6.0
    position: float = 0.25
    radius: float = 0.25
    contact: float = 1.0
    factor: float = 0.5
    load: float = 0.25
    adapt_window: int = 0

    def scaled(self, scale):
        """These settings with every step (x, y, r, f, load; ``m_max``) times ``scale``."""
        if scale == 1.0:
            return self
        return replace(self, position=self.position * scale, radius=self.radius * scale,
                       factor=self.factor * scale, load=self.load * scale, m_max=self.m_max * scale)

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError(f"probability must be in [0, 1], got {self.probability}")

    @classmethod
    def from_mapping(cls, data, source=None, field="mutation"):
        """Build from config: ``paper``, ``scaled``, or a mapping of the attributes.

        Raises
        ------
        InputError
            For an unknown mode or key, or a number out of range.
        """
        if data is None:
            return cls()
        if isinstance(data, str):
            data = {"mode": data}
        if not isinstance(data, dict):
            raise InputError(field, "must be 'paper', 'scaled' or a mapping", source)
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(map(str, data)) - known)
        if unknown:
            raise InputError(f"{field}.{unknown[0]}", f"unknown key (allowed: {', '.join(sorted(known))})", source)
        values = {}
        if "mode" in data:
            if data["mode"] not in MODES:
                raise InputError(f"{field}.mode", f"must be one of {', '.join(MODES)}, got {data['mode']!r}", source)
            values["mode"] = data["mode"]
        if "adapt_window" in data:
            v = data["adapt_window"]
            if isinstance(v, bool) or not isinstance(v, int) or not (v == 0 or 2 <= v <= 100_000):
                raise InputError(f"{field}.adapt_window", f"must be 0 (off) or an integer >= 2, got {v!r}", source)
            values["adapt_window"] = v
        for key in sorted(known - {"mode", "adapt_window"}):
            if key not in data:
                continue
            v = data[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise InputError(f"{field}.{key}", f"must be a finite number >= 0, got {v!r}", source)
            if key == "probability" and v > 1:
                raise InputError(f"{field}.probability", f"must be in [0, 1], got {v}", source)
            values[key] = float(v)
        return cls(**values)

    def column_steps(self, space):
        """Step sizes of the columns x, y, r, s, f and of the load: ((5,), float)."""
        if self.mode == "paper":
            return np.full(5, self.m_max), self.m_max
        x0, x1, y0, y1 = space.box
        steps = np.array(
            [
                self.position * (x1 - x0),
                self.position * (y1 - y0),
                self.radius * (space.radius[1] - space.radius[0]),
                self.contact * 1.0,
                self.factor * (space.factor[1] - space.factor[0]),
            ]
        )
        return steps, self.load * (space.load[1] - space.load[0])

    def step_vector(self, space, n_masks):
        """Step sizes of a whole design vector, shape (5 * n_masks + 1,)."""
        cols, load = self.column_steps(space)
        return np.append(np.tile(cols, n_masks), load)


def mutate(design, space, rng, settings=None):
    """One mutated copy of ``design``.

    Parameters
    ----------
    design : Design
        Parent; any number of masks.
    space : DesignSpace
        Bounds to clip to.
    rng : numpy.random.Generator
        Source of randomness. Exactly three arrays of 5m + 1 uniforms are drawn,
        in the order (selection, magnitude c, sign), whatever is selected, so the
        result is a pure function of the generator's seed and the parent.
    settings : MutationSettings, optional

    Returns
    -------
    Design
        Within the bounds of ``space``, s in {0, 1}. It may equal the parent
        (nothing selected, or every move clipped back).
    """
    st = MutationSettings() if settings is None else settings
    v = DesignSpace.to_vector(design)  # (n,)
    n = len(v)
    zeta = rng.random(n)
    c = rng.random(n)
    sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    selected = zeta < st.probability
    step = st.step_vector(space, len(design.masks))  # (n,)
    moved = np.where(selected, v + sign * c * step, v)
    return space.clip(DesignSpace.from_vector(moved))
