"""A candidate design: negative circular masks plus the input load."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError

#: Columns of :attr:`Design.masks`.
MASK_COLUMNS = ("x", "y", "r", "s", "f")

#: Largest number of masks a design file may hold (guards against hostile input).
MAX_MASKS = 100_000


@dataclass(frozen=True)
class Design:
    """Masks and input load of one candidate.

    Attributes
    ----------
    masks : ndarray, shape (m, 5)
        One row per mask: centre x, y (mm), radius r (mm), contact flag s (0 or 1)
        and disc radius factor f (-). A mask with s = 1 holds a rigid disc of
        radius f*r at its centre. ``m`` may be 0 (the whole region solid).
    load : float
        Input load (N), signed along the scene's ``input.direction``.
    """

    masks: np.ndarray
    load: float

    def __post_init__(self):
        masks = np.array(self.masks, dtype=float).reshape(-1, 5)
        masks.setflags(write=False)
        object.__setattr__(self, "masks", masks)
        object.__setattr__(self, "load", float(self.load))

    @property
    def discs(self):
        """Rigid discs of the masks with s = 1, as an array (k, 3) of x, y, radius (mm)."""
        held = self.masks[self.masks[:, 3] >= 0.5]
        return np.column_stack([held[:, 0], held[:, 1], held[:, 2] * held[:, 4]])

    @property
    def disc_masks(self):
        """Row of :attr:`masks` that holds each disc of :attr:`discs`, shape (k,)."""
        return np.flatnonzero(self.masks[:, 3] >= 0.5)

    def without_discs(self, discs):
        """The same design with discs ``discs`` (indices into :attr:`discs`) at radius 0.

        Their masks keep voiding the material and keep their rows, so every other disc
        keeps its number; a disc of radius 0 (f = 0) is never simulated.
        """
        rows = self.disc_masks[np.asarray(discs, dtype=np.int64)]
        if len(rows) == 0:
            return self
        masks = self.masks.copy()
        masks[rows, 4] = 0.0
        return Design(masks, self.load)

    @classmethod
    def from_mapping(cls, data, source=None):
        """Build a design from a parsed YAML mapping ``{masks: [[x,y,r,s,f],...], load: N}``.

        Raises
        ------
        InputError
            Naming the offending field when a key is missing, unknown, of the wrong
            type, not finite or out of range.
        """
        if not isinstance(data, dict):
            raise InputError("design", "must be a mapping with keys 'masks' and 'load'", source)
        unknown = sorted(set(map(str, data)) - {"masks", "load"})
        if unknown:
            raise InputError(unknown[0], "unknown key (allowed: masks, load)", source)
        if "load" not in data:
            raise InputError("load", "missing (input load in N)", source)
        load = data["load"]
        if isinstance(load, bool) or not isinstance(load, (int, float)) or not math.isfinite(load):
            raise InputError("load", f"must be a finite number (N), got {load!r}", source)
        rows = data.get("masks", [])
        if rows is None:
            rows = []
        if not isinstance(rows, list):
            raise InputError("masks", "must be a list of [x, y, r, s, f] rows", source)
        if len(rows) > MAX_MASKS:
            raise InputError("masks", f"too many masks ({len(rows)} > {MAX_MASKS})", source)
        masks = np.zeros((len(rows), 5))
        for i, row in enumerate(rows):
            masks[i] = _mask_row(row, f"masks[{i}]", source)
        return cls(masks, float(load))

    @classmethod
    def from_yaml(cls, path):
        """Read a design file. See :meth:`from_mapping` for the format."""
        from .yamlio import load_yaml_file

        return cls.from_mapping(load_yaml_file(path), source=str(path))

    def to_mapping(self):
        """Plain-Python form, suitable for ``yaml.safe_dump``."""
        return {"masks": [[float(v) for v in row] for row in self.masks], "load": self.load}


def _mask_row(row, field, source):
    if not isinstance(row, (list, tuple)) or len(row) != 5:
        raise InputError(field, "must be a list [x, y, r, s, f] of five numbers", source)
    values = []
    for name, v in zip(MASK_COLUMNS, row):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"{field}.{name}", f"must be a finite number, got {v!r}", source)
        values.append(float(v))
    x, y, r, s, f = values
    if r < 0:
        raise InputError(f"{field}.r", f"must be >= 0 mm, got {r}", source)
    if s not in (0.0, 1.0):
        raise InputError(f"{field}.s", f"must be 0 or 1, got {s}", source)
    if not 0.0 <= f < 1.0:
        raise InputError(f"{field}.f", f"must be in [0, 1), got {f}", source)
    return values
