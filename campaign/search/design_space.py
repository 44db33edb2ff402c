"""Bounds of the design variables, the design vector, and the initial design.

A design with m masks is the vector (length 5m + 1)::

    v = [x_0, y_0, r_0, s_0, f_0, x_1, ..., f_{m-1}, load]

i.e. ``design.masks.ravel()`` followed by the load. The design region's box
comes from the scene; everything else from the ``design_space`` config section.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from solver.inputs.design import Design
from solver.inputs.errors import InputError

#: Column index of each mask variable in a (m, 5) mask array.
X, Y, R, S, F = range(5)

#: Largest mask grid accepted from a config (guards against typos such as 1000 x 800).
MAX_GRID = 200


@dataclass(frozen=True)
class DesignSpace:
    """Bounds of the mask variables and the load.

    Attributes
    ----------
    box : tuple of float
        (x_min, x_max, y_min, y_max) of the design region (mm); mask centres stay inside.
    grid : tuple of int
        (nx, ny) masks of the initial design along x and y.
    radius : tuple of float
        (r_min, r_max) of mask radii (mm).
    factor : tuple of float
        (f_min, f_max) of the disc radius factor f (-); a disc has radius f*r.
    load : tuple of float
        (F_min, F_max) of the signed input load (N).
    """

    box: tuple
    grid: tuple = (10, 8)
    radius: tuple = (0.1, 6.0)
    factor: tuple = (0.0, 0.5)
    load: tuple = (-2000.0, 2000.0)

    def __post_init__(self):
        box = tuple(float(v) for v in self.box)
        if len(box) != 4 or not all(map(math.isfinite, box)) or box[1] <= box[0] or box[3] <= box[2]:
            raise ValueError(f"box must be (x_min, x_max, y_min, y_max) with max > min, got {self.box}")
        for name in ("radius", "factor", "load"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(f"{name} bounds must be finite with min <= max, got {getattr(self, name)}")
            object.__setattr__(self, name, (lo, hi))
        nx, ny = (int(v) for v in self.grid)
        if nx < 1 or ny < 1:
            raise ValueError(f"grid must be two positive integers, got {self.grid}")
        if self.radius[0] < 0 or self.factor[0] < 0 or self.factor[1] >= 1:
            raise ValueError("need r_min >= 0 and 0 <= f_min <= f_max < 1")
        object.__setattr__(self, "box", box)
        object.__setattr__(self, "grid", (nx, ny))

    # -- construction from config ---------------------------------------------------

    @classmethod
    def from_mapping(cls, data, box, source=None, field="design_space"):
        """Build from the ``design_space`` config mapping and the scene's box.

        Keys (all optional): ``grid: [nx, ny]``, ``radius: [r_min, r_max]`` (mm),
        ``factor: [f_min, f_max]``, ``load: [F_min, F_max]`` (N).

        Raises
        ------
        InputError
            Naming the offending key.
        """
        data = {} if data is None else data
        if not isinstance(data, dict):
            raise InputError(field, "must be a mapping", source)
        allowed = {"grid", "radius", "factor", "load"}
        unknown = sorted(set(map(str, data)) - allowed)
        if unknown:
            raise InputError(f"{field}.{unknown[0]}", f"unknown key (allowed: {', '.join(sorted(allowed))})", source)
        values = {}
        if "grid" in data:
            g = data["grid"]
            if (
                not isinstance(g, (list, tuple))
                or len(g) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_GRID for v in g)
            ):
                raise InputError(f"{field}.grid", f"must be [nx, ny], integers in [1, {MAX_GRID}], got {g!r}", source)
            values["grid"] = tuple(g)
        limits = {"radius": (0.0, math.inf), "factor": (0.0, 1.0 - 1e-12), "load": (-math.inf, math.inf)}
        for key, (lo_ok, hi_ok) in limits.items():
            if key in data:
                values[key] = _interval(data[key], f"{field}.{key}", source, lo_ok, hi_ok)
        return cls(box=tuple(box), **values)

    # -- sizes and bounds ------------------------------------------------------------

    @property
    def n_masks(self):
        """Masks of the initial design, nx * ny."""
        return self.grid[0] * self.grid[1]

    @property
    def pitch(self):
        """(px, py): spacing of the initial mask grid (mm)."""
        return ((self.box[1] - self.box[0]) / self.grid[0], (self.box[3] - self.box[2]) / self.grid[1])

    @property
    def column_bounds(self):
        """(lower, upper), each shape (5,): bounds of the columns x, y, r, s, f."""
        lower = np.array([self.box[0], self.box[2], self.radius[0], 0.0, self.factor[0]])
        upper = np.array([self.box[1], self.box[3], self.radius[1], 1.0, self.factor[1]])
        return lower, upper

    def vector_bounds(self, n_masks=None):
        """(lower, upper), each shape (5m + 1,), for designs of ``n_masks`` masks."""
        m = self.n_masks if n_masks is None else int(n_masks)
        lo, hi = self.column_bounds
        return np.append(np.tile(lo, m), self.load[0]), np.append(np.tile(hi, m), self.load[1])

    # -- vector <-> Design -----------------------------------------------------------

    @staticmethod
    def to_vector(design):
        """Design -> vector, shape (5m + 1,): masks row by row, then the load (N)."""
        return np.append(design.masks.ravel(), design.load)

    @staticmethod
    def from_vector(vector):
        """Vector, shape (5m + 1,) -> Design. Values are taken as they are (no clipping)."""
        v = np.asarray(vector, dtype=float).ravel()
        if (len(v) - 1) % 5:
            raise ValueError(f"a design vector has length 5m + 1, got {len(v)}")
        return Design(v[:-1].reshape(-1, 5), float(v[-1]))

    def clip(self, design):
        """The design with every variable clipped to its bounds and s thresholded at 0.5."""
        masks = np.array(design.masks, dtype=float)  # (m, 5) writable copy
        lo, hi = self.column_bounds
        masks = np.clip(masks, lo, hi)
        masks[:, S] = (masks[:, S] >= 0.5).astype(float)
        return Design(masks, float(np.clip(design.load, *self.load)))

    def check(self, design, source=None):
        """Raise InputError naming the first variable of ``design`` outside the bounds."""
        lo, hi = self.column_bounds
        for i, row in enumerate(design.masks):
            for j, name in enumerate("xyrsf"):
                if not lo[j] <= row[j] <= hi[j]:
                    raise InputError(
                        f"masks[{i}].{name}", f"{row[j]} outside the design space [{lo[j]}, {hi[j]}]", source
                    )
        if not self.load[0] <= design.load <= self.load[1]:
            raise InputError("load", f"{design.load} N outside [{self.load[0]}, {self.load[1]}] N", source)

    # -- initial designs -------------------------------------------------------------

    def initial_radius(self, volume_target=0.30, min_ligament=1.2):
        """Radius (mm) of the uniform initial grid.

        The smaller of

        * r_fill = sqrt((1 - V*) A / (m pi)): m disjoint discs of this radius in the
          box of area A leave the solid fraction V* (the start "near V*");
        * r_lig = (min(px, py) - min_ligament) / 2: neighbouring holes stay at least
          ``min_ligament`` (mm) apart and the edge strips at least half of it, so the
          start is one connected body,

        clipped to [r_min, r_max]. With the paper's region (43.3 x 38 mm, 10 x 8 masks)
        r_fill = 2.14 mm and r_lig = 1.17 mm: the ligament rule governs and the start
        has a solid fraction of about 0.79 (disc-area estimate); the volume penalty
        then drives the search towards V*.
        """
        x0, x1, y0, y1 = self.box
        r_fill = math.sqrt((1.0 - volume_target) * (x1 - x0) * (y1 - y0) / (self.n_masks * math.pi))
        r_lig = 0.5 * (min(self.pitch) - min_ligament)
        return float(np.clip(min(r_fill, r_lig), *self.radius))

    def initial_design(self, radius=None, volume_target=0.30, min_ligament=1.2, s=0, f=0.25, load=None,
                       keep_clear=None, clearance=2.5):
        """Uniform nx x ny grid of equal masks at the centres of the grid's cells.

        Mask (i, j) sits at (x_min + (i + 1/2) px, y_min + (j + 1/2) py) and has index
        j * nx + i (rows of constant y, x fastest).

        Parameters
        ----------
        radius : float, optional
            Mask radius (mm); by default :meth:`initial_radius` of
            ``volume_target`` and ``min_ligament``.
        volume_target : float
            Solid fraction the radius rule aims at (-).
        min_ligament : float
            Narrowest material ligament the radius rule keeps (mm). 2 mm is two
            cell circumradii of the paper's unit honeycomb; feasibility of the
            start is not checked here (no FE run): lower it for denser starts,
            raise it if the initial design is rejected.
        s : int
            Contact flag of every mask (0: plain holes, the default; discs
            appear by mutation).
        f : float
            Disc radius factor of every mask (-), used once s flips to 1.
        load : float, optional
            Input load (N); by default a quarter of the upper load bound (500 N
            for [-2000, 2000]).
        keep_clear : ndarray, shape (k, 2), optional
            Points the start must keep in material (the scene's ports and supported
            nodes): a mask is shrunk so that its circle stays ``clearance`` away from
            every such point, down to the smallest radius, so that a grid whose holes
            happen to fall on a port does not start cut off.
        clearance : float
            Material kept around each ``keep_clear`` point (mm).

        Returns
        -------
        Design
            Clipped to the bounds.
        """
        nx, ny = self.grid
        px, py = self.pitch
        r = self.initial_radius(volume_target, min_ligament) if radius is None else float(radius)
        gx, gy = np.meshgrid(self.box[0] + (np.arange(nx) + 0.5) * px, self.box[2] + (np.arange(ny) + 0.5) * py)
        m = nx * ny
        radii = np.full(m, r)
        if keep_clear is not None and len(keep_clear):
            centres = np.column_stack([gx.ravel(), gy.ravel()])
            gap = np.min(np.linalg.norm(centres[:, None, :] - np.asarray(keep_clear)[None], axis=2), axis=1)
            radii = np.minimum(radii, np.maximum(self.radius[0], gap - clearance))
        masks = np.column_stack([gx.ravel(), gy.ravel(), radii, np.full(m, float(s)), np.full(m, float(f))])
        if load is None:
            load = 0.25 * self.load[1] if self.load[1] > 0 else 0.5 * (self.load[0] + self.load[1])
        return self.clip(Design(masks, load))

    def initial_design_from_mapping(self, data, source=None, base_dir=None, field="initial", keep_clear=None):
        """Initial design from config: ``{file: design.yaml}`` or keyword arguments of
        :meth:`initial_design` (``radius``, ``volume_target``, ``min_ligament``, ``s``,
        ``f``, ``load``). A design file must lie inside the design space.
        """
        import os

        data = {} if data is None else data
        if not isinstance(data, dict):
            raise InputError(field, "must be a mapping", source)
        if "file" in data:
            if len(data) > 1:
                raise InputError(f"{field}.file", "cannot be combined with other keys", source)
            path = data["file"]
            if not isinstance(path, str):
                raise InputError(f"{field}.file", "must be a path", source)
            if base_dir is not None and not os.path.isabs(path):
                path = os.path.join(base_dir, path)
            design = Design.from_yaml(path)
            self.check(design, path)
            return design
        allowed = {"radius", "volume_target", "min_ligament", "s", "f", "load", "clearance"}
        unknown = sorted(set(map(str, data)) - allowed)
        if unknown:
            allowed_text = ", ".join(["file"] + sorted(allowed))
            raise InputError(f"{field}.{unknown[0]}", f"unknown key (allowed: {allowed_text})", source)
        kw = {}
        for key, value in data.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InputError(f"{field}.{key}", f"must be a finite number, got {value!r}", source)
            kw[key] = float(value)
        if "s" in kw and kw["s"] not in (0.0, 1.0):
            raise InputError(f"{field}.s", f"must be 0 or 1, got {kw['s']}", source)
        if "volume_target" in kw and not 0.0 <= kw["volume_target"] < 1.0:
            raise InputError(f"{field}.volume_target", f"must be in [0, 1), got {kw['volume_target']}", source)
        if "min_ligament" in kw and kw["min_ligament"] < 0:
            raise InputError(f"{field}.min_ligament", f"must be >= 0 mm, got {kw['min_ligament']}", source)
        if "radius" in kw and not self.radius[0] <= kw["radius"] <= self.radius[1]:
            raise InputError(f"{field}.radius", f"must be in [{self.radius[0]}, {self.radius[1]}] mm", source)
        if "f" in kw and not self.factor[0] <= kw["f"] <= self.factor[1]:
            raise InputError(f"{field}.f", f"must be in [{self.factor[0]}, {self.factor[1]}]", source)
        if "load" in kw and not self.load[0] <= kw["load"] <= self.load[1]:
            raise InputError(f"{field}.load", f"must be in [{self.load[0]}, {self.load[1]}] N", source)
        return self.initial_design(keep_clear=keep_clear, **kw)

    def perturbed_design(self, base, rng, jitter=0.25, radius_scale=(0.5, 1.0), load_scale=(0.5, 1.5)):
        """A random re-draw around ``base`` (used for deterministic restarts).

        Each centre moves by U(-jitter, jitter) * (px, py); each radius is
        multiplied by U(*radius_scale) (never larger than in ``base`` by default,
        so ligaments do not get thinner); s and f are kept; the load is multiplied
        by U(*load_scale) and its sign flipped with probability 1/2. The result is
        clipped. Draw order is fixed, so the design is a pure function of ``rng``'s seed.
        """
        masks = np.array(base.masks, dtype=float)  # (m, 5)
        m = len(masks)
        shift = rng.uniform(-jitter, jitter, size=(m, 2)) * np.array(self.pitch)  # (m, 2)
        scale = rng.uniform(radius_scale[0], radius_scale[1], size=m)  # (m,)
        load_factor = rng.uniform(load_scale[0], load_scale[1])
        sign = -1.0 if rng.random() < 0.5 else 1.0
        masks[:, [X, Y]] += shift
        masks[:, R] *= scale
        return self.clip(Design(masks, sign * load_factor * base.load))


def _interval(value, field, source, lo_ok, hi_ok):
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise InputError(field, f"must be [min, max], got {value!r}", source)
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(field, f"must hold two finite numbers, got {value!r}", source)
    lo, hi = float(value[0]), float(value[1])
    if lo > hi:
        raise InputError(field, f"min must not exceed max, got {value!r}", source)
    if lo < lo_ok or hi > hi_ok:
        raise InputError(field, f"must lie within [{lo_ok}, {hi_ok}], got {value!r}", source)
    return (lo, hi)
