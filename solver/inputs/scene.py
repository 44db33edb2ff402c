"""The scene: design region, material, boundary conditions, effects and fidelity.

Read from YAML with :meth:`Scene.from_yaml`; every key is documented in ``docs/scene.md``.
All lengths in mm, forces in N, moduli in MPa.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .errors import InputError
from .honeycomb import honeycomb
from .schema import Reader


@dataclass(frozen=True)
class Support:
    """Nodes inside ``box`` = (x0, y0, x1, y1) (mm) have the components ``fix`` held at zero."""

    box: tuple
    fix: str = "xy"


@dataclass(frozen=True)
class Obstacle:
    """A fixed rigid disc of the scene (mm)."""

    center: tuple
    radius: float


@dataclass(frozen=True)
class Smoothing:
    passes: int = 10
    remove_unaffected_cells: bool = True
    min_cell_area: float = 0.05  #: cells smaller than this fraction of a regular cell are dropped


@dataclass(frozen=True)
class Effects:
    geometric_nonlinearity: bool = True
    contact: str = "auto"  #: auto | on | off
    friction: float = 0.0  #: Coulomb coefficient mu
    self_contact: str = "auto"  #: auto | on | off (contact between boundary segments)


@dataclass(frozen=True)
class Fidelity:
    # The defaults are the measured "standard" preset (solver/inputs/presets.py, docs/accuracy.md).
    quadrature: int = 12  #: points per sub-triangle: 1, 3, 6, 7, 12 or 25
    gradient_correction: bool = True
    load_steps: int = 5  #: nominal equal load increments
    residual_tol: float = 1e-6  #: Newton: |R_free| <= tol * max(|F_ext|, 1 N)
    max_newton_iterations: int = 25  #: per increment
    turn_tol: float = 5.0  #: largest turn (deg) of the traced path between successive chords; 0: off
    #: Elements per honeycomb cell: 0 is one MVC element (the paper's); k >= 1 cuts each cell
    #: into 6 * 4**(k - 1) quadratic triangles (solver/geometry/subcell.py, docs/accuracy.md).
    subcell: int = 0


@dataclass(frozen=True)
class ContactSettings:
    penalty: float = 3.0  #: penalty = penalty * E / cell_radius (N/mm^3); docs/contact.md, "Penalty"
    penetration_tol: float = 1e-3  #: fraction of the cell radius
    multiplier_tol: float = 1e-2  #: relative change of the contact force per augmentation
    max_augmentations: int = 25
    freeze_after: int = 8  #: Newton iterations after which the active set is frozen
    onset_tol: float = 0.05  #: locate contact onset to this fraction of a nominal increment
    tangential_penalty: float = 1.0 / 3.0  #: eps_t / eps (eps_t = 1 x E / cell_radius at the default penalty)
    reach_margin: float = 2.0  #: broad-phase margin in cell radii beyond the displacement bound
    #: A design disc meeting the material at rest: "void" the design (infeasible, the paper's
    #: rule) or "drop" the disc from that analysis (docs/contact.md, "Rest rule").
    rest_overlap: str = "void"


@dataclass(frozen=True)
class Limits:
    max_cutbacks: int = 8  #: consecutive halvings of one increment
    max_increments: int = 400  #: increments beyond the nominal load steps (retries, cut halves)
    deadline: float = 30.0  #: wall-clock seconds for one analysis (cooperative)
    #: Failed increment solves (each one cut back) allowed per analysis; 0: no budget.
    max_failed_increments: int = 16
    #: Newton iterations allowed per analysis, per nominal load step (at least 10 steps'
    #: worth); 0: no budget.
    newton_budget_per_step: int = 100
    #: Newton gives up an increment (it is cut back) when the smallest residual of this
    #: many iterations in a row is not below ``STALL_REDUCTION`` of the smallest of the
    #: iterations before them (solver.mechanics.newton); 0: off (every increment may use
    #: ``fidelity.max_newton_iterations``).
    newton_stall: int = 10
    #: Increments failing after an accepted one (a run of halvings counts once) allowed
    #: while the load level advances by less than ``stall_progress`` of a nominal step:
    #: the one that reaches it ends the analysis (a limit point under load control);
    #: 0: no such budget.
    max_stalled_failures: int = 4
    stall_progress: float = 0.125  #: fraction of a nominal load step that counts as progress
    #: Failed increments during which Newton met an indefinite tangent (it reversed a
    #: direction along which the potential rose) allowed per analysis: the one that
    #: reaches it ends the analysis (the equilibrium branch has lost its stability, the
    #: structure would snap; no converged design of the traced main-job mix had more
    #: than 5, docs/scene.md); 0: no such budget.
    max_unstable_failures: int = 6


@dataclass(frozen=True)
class Scene:
    """Everything about an analysis that is not the design.

    Attributes
    ----------
    cells_x, cells_y : int
        Honeycomb size (cells per even row, cell rows).
    cell_radius : float
        Cell circumradius (mm).
    E, nu, thickness : float
        Young's modulus (MPa), Poisson's ratio, out-of-plane thickness (mm).
    supports : tuple of Support
    input_point, input_direction : tuple
        Load application point (mm; the nearest node is loaded) and unit direction.
    output_point : tuple
        Output port (mm; the nearest node is traced).
    obstacles : tuple of Obstacle
    smoothing, effects, fidelity, contact, limits : settings dataclasses
    name : str
    extra : dict
        Keys the solver does not interpret (``design_space``), kept for the campaign.
    """

    cells_x: int = 25
    cells_y: int = 25
    cell_radius: float = 1.0
    E: float = 2100.0
    nu: float = 0.3
    thickness: float = 5.0
    supports: tuple = ()
    input_point: tuple = (0.0, 0.0)
    input_direction: tuple = (1.0, 0.0)
    output_point: tuple = (0.0, 0.0)
    obstacles: tuple = ()
    smoothing: Smoothing = field(default_factory=Smoothing)
    effects: Effects = field(default_factory=Effects)
    fidelity: Fidelity = field(default_factory=Fidelity)
    contact: ContactSettings = field(default_factory=ContactSettings)
    limits: Limits = field(default_factory=Limits)
    name: str = "scene"
    extra: dict = field(default_factory=dict, compare=False)

    @property
    def mesh(self):
        """The full regular :class:`~solver.inputs.honeycomb.Honeycomb` (cached)."""
        return honeycomb(self.cells_x, self.cells_y, self.cell_radius)

    @property
    def input_node(self):
        return _nearest_node(self.mesh.nodes, self.input_point)

    @property
    def output_node(self):
        return _nearest_node(self.mesh.nodes, self.output_point)

    @property
    def obstacle_array(self):
        """Scene discs as an array (k, 3): x, y, radius (mm)."""
        return np.array([[*o.center, o.radius] for o in self.obstacles], dtype=float).reshape(-1, 3)

    def with_changes(self, **sections):
        """A copy with whole fields or settings replaced, e.g. ``fidelity={"quadrature": 25}``."""
        updates = {}
        for key, value in sections.items():
            current = getattr(self, key)
            if isinstance(value, dict) and hasattr(current, "__dataclass_fields__"):
                value = replace(current, **value)
            updates[key] = value
        return replace(self, **updates)

    @classmethod
    def from_yaml(cls, path):
        """Read and validate a scene file (see ``docs/scene.md``)."""
        from .yamlio import load_yaml_file

        return cls.from_mapping(load_yaml_file(path), source=str(path))

    @classmethod
    def from_mapping(cls, data, source=None):
        """Validate a parsed scene mapping; raises :class:`InputError` naming the field."""
        root = Reader(data, "", source, SCENE_KEYS)
        scene = cls(
            name=_name(root),
            **_domain(root.sub("domain", {"cells_x", "cells_y", "cell_radius"})),
            **_material(root.sub("material", {"E", "nu", "thickness"})),
            supports=_supports(root),
            **_ports(root),
            obstacles=_obstacles(root),
            smoothing=_settings(root, "smoothing", Smoothing, SMOOTHING_RULES),
            effects=_effects(root.sub("effects", {"geometric_nonlinearity", "contact", "friction", "self_contact"})),
            fidelity=_fidelity(root),
            contact=_settings(root, "contact", ContactSettings, CONTACT_RULES),
            limits=_settings(root, "limits", Limits, LIMIT_RULES),
            extra={k: data[k] for k in OPAQUE_KEYS if k in data},
        )
        _check_geometry(scene, root)
        return scene


SCENE_KEYS = {
    "name", "domain", "material", "supports", "input", "output", "obstacles",
    "smoothing", "effects", "fidelity", "contact", "limits", "design_space",
}
#: Keys kept verbatim for the campaign layer.
OPAQUE_KEYS = ("design_space",)

#: Validation rules of the settings sections: key -> (kind, low, high[, low_open]).
SMOOTHING_RULES = {
    "passes": ("int", 0, 100),
    "remove_unaffected_cells": ("bool",),
    "min_cell_area": ("num", 0.0, 0.9),
}
FIDELITY_RULES = {
    "quadrature": ("choice", (1, 3, 6, 7, 12, 25)),
    "gradient_correction": ("bool",),
    "load_steps": ("int", 1, 1000),
    "residual_tol": ("num", 1e-14, 1e-2),
    "max_newton_iterations": ("int", 1, 200),
    "turn_tol": ("num", 0.0, 90.0),
    "subcell": ("int", 0, 3),
}
CONTACT_RULES = {
    "penalty": ("num", 1e-3, 1e6),
    "penetration_tol": ("num", 1e-8, 0.5),
    "multiplier_tol": ("num", 1e-8, 1.0),
    "max_augmentations": ("int", 1, 200),
    "freeze_after": ("int", 1, 200),
    "onset_tol": ("num", 1e-4, 1.0),
    "tangential_penalty": ("num", 1e-4, 10.0),
    "reach_margin": ("num", 0.0, 100.0),
    "rest_overlap": ("choice", ("void", "drop")),
}
LIMIT_RULES = {
    "max_cutbacks": ("int", 0, 40),
    "max_increments": ("int", 1, 100_000),
    "deadline": ("num", 0.0, 86_400.0),
    "max_failed_increments": ("int", 0, 100_000),
    "newton_budget_per_step": ("int", 0, 100_000),
    "newton_stall": ("int", 0, 200),
    "max_stalled_failures": ("int", 0, 100_000),
    "stall_progress": ("num", 0.0, 1.0),
    "max_unstable_failures": ("int", 0, 100_000),
}


def _name(root):
    name = root.raw("name", "scene")
    if not isinstance(name, str) or not name or len(name) > 200:
        raise root.error("name", "must be a non-empty string of at most 200 characters")
    return name


def _domain(r):
    return dict(
        cells_x=r.integer("cells_x", 25, 1, 400),
        cells_y=r.integer("cells_y", 25, 1, 400),
        cell_radius=r.number("cell_radius", 1.0, 0.0, 1e4, low_open=True),
    )


def _material(r):
    return dict(
        E=r.number("E", 2100.0, 0.0, 1e7, low_open=True),
        nu=r.number("nu", 0.3, -0.99, 0.49),
        thickness=r.number("thickness", 5.0, 0.0, 1e4, low_open=True),
    )


def _supports(root):
    supports = []
    for item, prefix in root.items("supports", 100):
        r = Reader(item, prefix, root.source, {"box", "fix"})
        x0, y0, x1, y1 = r.vector("box", 4)
        if x1 < x0 or y1 < y0:
            raise r.error("box", f"must be [x0, y0, x1, y1] with x0 <= x1 and y0 <= y1, got {[x0, y0, x1, y1]}")
        supports.append(Support((x0, y0, x1, y1), r.choice("fix", ("x", "y", "xy"), "xy")))
    if not supports:
        raise root.error("supports", "at least one support is needed")
    return tuple(supports)


def _ports(root):
    inp = root.sub("input", {"point", "direction"})
    out = root.sub("output", {"point"})
    direction = np.array(inp.vector("direction", 2, (1.0, 0.0), nonzero=True))
    direction = direction / np.linalg.norm(direction)
    return dict(
        input_point=inp.vector("point", 2),
        input_direction=tuple(float(v) for v in direction),
        output_point=out.vector("point", 2),
    )


def _obstacles(root):
    obstacles = []
    for item, prefix in root.items("obstacles", 1000):
        r = Reader(item, prefix, root.source, {"center", "radius"})
        obstacles.append(Obstacle(r.vector("center", 2), r.number("radius", None, 0.0, 1e4, low_open=True)))
    return tuple(obstacles)


def _effects(r):
    return Effects(
        geometric_nonlinearity=r.boolean("geometric_nonlinearity", True),
        contact=r.choice("contact", ("auto", "on", "off"), "auto"),
        friction=r.number("friction", 0.0, 0.0, 2.0),
        self_contact=r.choice("self_contact", ("auto", "on", "off"), "auto"),
    )


def _fidelity(root):
    """The fidelity section: a named preset (optional) with any key overriding it."""
    from .presets import PRESETS

    section = root.raw("fidelity") or {}
    name = section.get("preset") if isinstance(section, dict) else None
    if name is None:
        return _settings(root, "fidelity", Fidelity, FIDELITY_RULES, extra_keys={"preset"})
    if name not in PRESETS:
        raise root.sub("fidelity", set(FIDELITY_RULES) | {"preset"}).error(
            "preset", f"must be one of {', '.join(PRESETS)}, got {name!r}")
    return _settings(root, "fidelity", Fidelity, FIDELITY_RULES, Fidelity(**PRESETS[name]), {"preset"})


def _settings(root, key, cls, rules, defaults=None, extra_keys=frozenset()):
    r = root.sub(key, set(rules) | set(extra_keys))
    defaults = cls() if defaults is None else defaults
    values = {}
    for name, rule in rules.items():
        default = getattr(defaults, name)
        if rule[0] == "bool":
            values[name] = r.boolean(name, default)
        elif rule[0] == "choice":
            values[name] = r.choice(name, rule[1], default)
        elif rule[0] == "int":
            values[name] = r.integer(name, default, rule[1], rule[2])
        else:
            values[name] = r.number(name, default, rule[1], rule[2])
    return cls(**values)


def _check_geometry(scene, root):
    mesh = scene.mesh
    lo, hi = mesh.nodes.min(axis=0), mesh.nodes.max(axis=0)
    for i, support in enumerate(scene.supports):
        if not _nodes_in_box(mesh.nodes, support.box).any():
            raise InputError(f"supports[{i}].box", "holds no node of the design region", root.source)
    for key, point in (("input.point", scene.input_point), ("output.point", scene.output_point)):
        p = np.asarray(point)
        if np.any(p < lo - scene.cell_radius) or np.any(p > hi + scene.cell_radius):
            raise InputError(key, f"lies outside the design region {tuple(lo)}-{tuple(hi)}", root.source)


def _nodes_in_box(nodes, box):
    x0, y0, x1, y1 = box
    return (nodes[:, 0] >= x0) & (nodes[:, 0] <= x1) & (nodes[:, 1] >= y0) & (nodes[:, 1] <= y1)


def _nearest_node(nodes, point):
    return int(np.argmin(np.sum((nodes - np.asarray(point)) ** 2, axis=1)))


def support_mask(scene):
    """Fixed components of every node of the full mesh: bool array (p, 2)."""
    mesh = scene.mesh
    fixed = np.zeros((len(mesh.nodes), 2), dtype=bool)
    for support in scene.supports:
        inside = _nodes_in_box(mesh.nodes, support.box)
        if "x" in support.fix:
            fixed[inside, 0] = True
        if "y" in support.fix:
            fixed[inside, 1] = True
    return fixed
