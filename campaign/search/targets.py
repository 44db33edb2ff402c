"""Prescribed output-port paths read from ``configs/targets/*.yaml``.

A target file is::

    points: [[0, 0], [2.0, 0.0], [3.0, 1.5]]   # mm, relative to the output port
    note: why this path should be reachable

or, for a path drawn in CAD, ``drawing: {file: kink.svg}`` instead of
``points`` (an SVG shape or a DXF polyline, sampled to points and then checked
like a point list; see :mod:`campaign.search.drawn_targets`).

Paths are displacements of the output port, so they normally start at the
origin; the objective is translation invariant, so this is a convention, not a
requirement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from solver.inputs.errors import InputError

#: Largest number of points a target may hold.
MAX_POINTS = 10_000
#: Largest coordinate magnitude accepted (mm); a ~40 mm mechanism cannot trace metres.
MAX_COORDINATE = 1000.0
#: Shortest accepted target length (mm).
MIN_LENGTH = 1e-3
#: Turning angles closer than this to +-pi (rad) are an exact reversal, whose sign is ambiguous.
REVERSAL_TOLERANCE = 1e-6


@dataclass(frozen=True)
class TargetPath:
    """A validated target path.

    Attributes
    ----------
    points : ndarray, shape (q, 2)
        Vertices in order (mm), read-only.
    note : str
        Why the path should be reachable (free text).
    name : str
        Short name, by default the file stem.
    """

    points: np.ndarray
    note: str = ""
    name: str = ""

    def __post_init__(self):
        p = np.array(self.points, dtype=float).reshape(-1, 2)
        p.setflags(write=False)
        object.__setattr__(self, "points", p)

    @property
    def length(self):
        """Arc length (mm)."""
        return float(np.sum(np.hypot(*np.diff(self.points, axis=0).T)))

    @classmethod
    def from_mapping(cls, data, source=None, name="", files=None):
        """Build from a parsed mapping ``{points: [[x, y], ...], note: str, name: str}``.

        ``drawing: {...}`` may stand instead of ``points``
        (:func:`campaign.search.drawn_targets.drawn_points`); its samples are
        checked like a point list, with fields named ``drawing.points[i]``.

        Parameters
        ----------
        data : object
            The parsed target file.
        source : str, optional
            The target file (for messages; a drawing is relative to it).
        name : str, optional
            Default name (a ``name`` key overrides it).
        files : mapping of str to str, optional
            Texts of referenced files by absolute path (a campaign's carried
            files); a drawing not found here is read from disk.

        Raises
        ------
        InputError
            If keys are missing or unknown, there are fewer than 2 or more than
            :data:`MAX_POINTS` points, a coordinate is not a finite number or
            exceeds :data:`MAX_COORDINATE`, the path is shorter than
            :data:`MIN_LENGTH`, or it reverses exactly (turning angle +-180 deg);
            or the drawing cannot be read (see ``drawn_targets``).
        """
        if not isinstance(data, dict):
            raise InputError("target", "must be a mapping with keys 'points' and 'note'", source)
        unknown = sorted(set(map(str, data)) - {"points", "drawing", "note", "name"})
        if unknown:
            raise InputError(unknown[0], "unknown key (allowed: points, drawing, note, name)", source)
        if "points" in data and "drawing" in data:
            raise InputError("drawing", "give either 'points' or 'drawing', not both", source)
        if "drawing" in data:
            from campaign.search.drawn_targets import drawn_points

            field, rows = "drawing.points", drawn_points(data["drawing"], MAX_POINTS, source, files).tolist()
        elif "points" in data:
            field, rows = "points", data["points"]
        else:
            raise InputError("points", "missing (list of [x, y] in mm, or 'drawing' for a drawn path)", source)
        points = _points(rows, field, source)
        note = data.get("note", "")
        if not isinstance(note, str):
            raise InputError("note", "must be text", source)
        name = data.get("name", name)
        if not isinstance(name, str):
            raise InputError("name", "must be text", source)
        _check_geometry(points, source, field)
        return cls(points, note, name)

    @classmethod
    def from_yaml(cls, path):
        """Read and validate a target file; the name defaults to the file stem."""
        import os

        from solver.inputs.yamlio import load_yaml_file

        stem = os.path.splitext(os.path.basename(os.fspath(path)))[0]
        return cls.from_mapping(load_yaml_file(path), source=str(path), name=stem)


def _points(rows, field, source):
    """``rows`` checked as a list of 2 to :data:`MAX_POINTS` pairs; shape (q, 2), mm."""
    if not isinstance(rows, list):
        raise InputError(field, "must be a list of [x, y] pairs", source)
    if not 2 <= len(rows) <= MAX_POINTS:
        raise InputError(field, f"must hold 2 to {MAX_POINTS} points, got {len(rows)}", source)
    return np.array([_point(row, f"{field}[{i}]", source) for i, row in enumerate(rows)])


def _point(row, field, source):
    if not isinstance(row, (list, tuple)) or len(row) != 2:
        raise InputError(field, "must be a pair [x, y] (mm)", source)
    for axis, v in zip("xy", row):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"{field}.{axis}", f"must be a finite number (mm), got {v!r}", source)
        if abs(v) > MAX_COORDINATE:
            raise InputError(f"{field}.{axis}", f"must be within +-{MAX_COORDINATE} mm, got {v}", source)
    return [float(row[0]), float(row[1])]


def _check_geometry(points, source, field="points"):
    seg = np.diff(points, axis=0)  # (q-1, 2)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    if lengths.sum() < MIN_LENGTH:
        raise InputError(field, f"path is degenerate (length {lengths.sum():g} mm < {MIN_LENGTH} mm)", source)
    idx = np.flatnonzero(lengths > 0)  # segments with a direction
    psi = np.arctan2(seg[idx, 1], seg[idx, 0])
    turn = np.abs(np.mod(np.diff(psi) + math.pi, 2 * math.pi) - math.pi)  # |turning| in [0, pi]
    bad = np.flatnonzero(turn > math.pi - REVERSAL_TOLERANCE)
    if len(bad):
        raise InputError(
            f"{field}[{idx[bad[0] + 1]}]",
            "path reverses exactly (180 deg turn), whose turning sign is ambiguous; offset the return leg slightly",
            source,
        )
