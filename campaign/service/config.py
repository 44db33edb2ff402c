"""Campaign YAML: strict schema, defaults, and the physics/operational split.

A campaign file is read once (by rank 0 under MPI), validated here and turned
into a :class:`CampaignConfig`, a plain, picklable object that is broadcast to
every rank. Every key is documented in ``docs/campaign.md``; every problem
raises :class:`~solver.inputs.errors.InputError` naming the dotted field and the file.

Paths of scene, target and design files are relative to the campaign file's
directory; ``output`` is relative to the current working directory.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os

import numpy as np
from dataclasses import dataclass, field, replace

from solver.inputs.errors import InputError
from solver.inputs.schema import Reader
from solver.inputs.yamlio import load_yaml_file, parse_yaml_text

#: Schema version of campaign files this code reads.
CONFIG_VERSION = 1

#: Keys of each section (``""`` is the top level). The sections in
#: :data:`DELEGATED` belong to the chain's modules, which validate them.
SECTIONS = {
    "": {
        "version", "name", "seed", "output", "evaluator", "chains", "design_space", "initial",
        "mutation", "objective", "stopping", "restart", "portfolio", "evaluation", "synthetic", "parallel",
        "circuit_breaker", "store", "progress",
    },
    "chains": {"scenes", "targets", "replicas"},
    "evaluation": {"deadline_s", "deadline_clock", "rest_overlap", "kill_after_s", "verify_subcell",
                   "verify_deadline_s", "subcell", "screen_margin"},
    "synthetic": {"cost_s", "jitter", "work", "fault", "fault_fraction", "fault_sleep_s"},
    "parallel": {"speculation", "master_evaluates", "prefetch", "heartbeat_timeout_s", "min_useful_share", "backend",
                 "dask_scheduler"},
    "circuit_breaker": {"enabled", "window", "max_failure_fraction"},
    "store": {"checkpoint_interval_s"},
    "progress": {"mode", "log_interval_s"},
}

#: Sections validated by the module that uses them (see :func:`_delegated`).
DELEGATED = ("design_space", "initial", "mutation", "objective", "stopping", "restart", "portfolio")

#: Fields whose change alters the trajectory of steps already taken. A resume
#: with any of these changed is refused. Everything else (budgets, stopping
#: rules, deadlines, parallelism, display, checkpoint cadence) may change.
PHYSICS_FIELDS = (
    "seed", "evaluator", "chains.scenes", "chains.targets", "chains.replicas", "design_space",
    "initial", "mutation", "objective", "restart", "synthetic.fault", "synthetic.fault_fraction",
    "evaluation.rest_overlap", "portfolio",
)
#: Physics fields that enter the campaign identity only when set (not null), so that the
#: identity of a campaign that does not use them is what it was before they existed.
OPTIONAL_PHYSICS_FIELDS = ("evaluation.subcell", "evaluation.screen_margin")

#: ``evaluation.rest_overlap``: ``scene`` keeps each scene file's own ``contact.rest_overlap``.
REST_OVERLAP = ("scene", "void", "drop")

EVALUATORS = ("solver", "synthetic")
#: ``evaluation.deadline_clock``: the evaluating thread's CPU time, or the wall clock
#: (see :func:`campaign.service.evaluator.deadline_clock`).
DEADLINE_CLOCKS = ("cpu", "wall")
SYNTHETIC_WORK = ("spin", "sleep")
SYNTHETIC_FAULTS = ("none", "raise", "nan", "sleep", "exit", "hang", "infeasible")
PROGRESS_MODES = ("auto", "live", "log", "quiet")
#: ``parallel.backend``: the engine of parallel runs (``--executor`` overrides it).
BACKENDS = ("builtin", "futures", "dask")


@dataclass(frozen=True)
class ChainSpec:
    """Identity of one chain: which scene, which target, which replica."""

    chain_id: int
    scene: int
    target: int
    replica: int


@dataclass(frozen=True)
class CampaignConfig:
    """A validated campaign.

    Attributes
    ----------
    source : str
        The campaign file (as given).
    text : str
        Its text, stored verbatim in the results store.
    data : dict
        The resolved configuration: every key present, defaults filled in,
        file paths absolute. Plain YAML/JSON types only.
    files : dict
        Referenced file (absolute path) -> its text. Scenes, targets and the
        initial design travel with the config so workers never read files.
    """

    source: str
    text: str
    data: dict
    files: dict = field(default_factory=dict)

    # -- convenient views -------------------------------------------------
    @property
    def name(self):
        return self.data["name"]

    @property
    def seed(self):
        return self.data["seed"]

    @property
    def output(self):
        return self.data["output"]

    @property
    def evaluator(self):
        return self.data["evaluator"]

    @property
    def steps(self):
        """Step budget of every chain."""
        return self.data["stopping"]["steps"]

    def section(self, name):
        """A copy of one section, safe to modify."""
        return copy.deepcopy(self.data[name])

    def chain_specs(self):
        """Chains in id order: scenes (slowest) x targets x replicas (fastest)."""
        ch = self.data["chains"]
        specs, chain_id = [], 0
        for s in range(len(ch["scenes"])):
            for t in range(len(ch["targets"])):
                for r in range(ch["replicas"]):
                    specs.append(ChainSpec(chain_id, s, t, r))
                    chain_id += 1
        return specs

    def parsed_file(self, path):
        """The parsed YAML of a referenced file (from the carried text, not the disk)."""
        return parse_yaml_text(self.files[path], path)

    # -- overrides and identity ------------------------------------------
    def with_steps(self, steps):
        """The same campaign with every chain's step budget set to ``steps``."""
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise InputError("--steps", f"must be a positive integer, got {steps!r}")
        data = copy.deepcopy(self.data)
        data["stopping"]["steps"] = steps
        return replace(self, data=data)

    def with_output(self, output):
        data = copy.deepcopy(self.data)
        data["output"] = str(output)
        return replace(self, data=data)

    def physics(self):
        """The fields that decide the trajectory, as a nested dict.

        Referenced files enter by content hash (and by position in their lists),
        not by path, so moving a checkout does not change the campaign identity.
        """
        out = {}
        for dotted in PHYSICS_FIELDS:
            value = copy.deepcopy(_get(self.data, dotted))
            if dotted == "chains.scenes":
                value = [_sha256(self.files[p]) for p in value]
            elif dotted == "chains.targets":
                value = [_target_sha256(self.files, p) for p in value]
            elif dotted == "initial" and "file" in value:
                value["file"] = _sha256(self.files[value["file"]])
            _set(out, dotted, value)
        for dotted in OPTIONAL_PHYSICS_FIELDS:
            if _get(self.data, dotted) is not None:
                _set(out, dotted, copy.deepcopy(_get(self.data, dotted)))
        return out

    def physics_sha256(self):
        return _sha256(canonical_json(self.physics()))

    def to_json(self):
        """The resolved configuration as canonical JSON text."""
        return canonical_json(self.data)


def canonical_json(value):
    """Deterministic JSON text (sorted keys, no whitespace) of plain data."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def physics_differences(old, new, prefix=""):
    """Dotted names of the fields that differ between two :meth:`physics` dicts."""
    if isinstance(old, dict) and isinstance(new, dict):
        diffs = []
        for key in sorted(set(old) | set(new)):
            name = f"{prefix}.{key}" if prefix else str(key)
            diffs += physics_differences(old.get(key), new.get(key), name)
        return diffs
    return [] if old == new else [prefix or "(root)"]


def load_config(path):
    """Read, validate and resolve a campaign file.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    CampaignConfig

    Raises
    ------
    InputError
        Naming the field and the file for every problem: unknown keys, wrong
        types, out-of-range values, missing or unreadable referenced files.
    """
    path = os.fspath(path)
    raw = load_yaml_file(path)
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    return resolve(raw, path, text)


def resolve(raw, source, text=""):
    """Validate a parsed campaign mapping (see :func:`load_config`)."""
    root = Reader(raw, "", source, SECTIONS[""])
    version = root.integer("version")
    if version != CONFIG_VERSION:
        raise root.error("version", f"must be {CONFIG_VERSION} (this build reads version {CONFIG_VERSION})")
    base = os.path.dirname(os.path.abspath(source))
    files = {}
    name = _name(root, source)
    data = {
        "version": version,
        "name": name,
        "seed": root.integer("seed", 0, low=0, high=2**63 - 1),
        "output": _string(root, "output", f"results/{name}.h5"),
        "evaluator": root.choice("evaluator", EVALUATORS, "solver"),
        "chains": _chains(root.sub("chains", SECTIONS["chains"]), base, files),
        "evaluation": _evaluation(root.sub("evaluation", SECTIONS["evaluation"])),
        "synthetic": _synthetic(root.sub("synthetic", SECTIONS["synthetic"])),
        "parallel": _parallel(root.sub("parallel", SECTIONS["parallel"])),
        "circuit_breaker": _breaker(root.sub("circuit_breaker", SECTIONS["circuit_breaker"])),
        "store": {"checkpoint_interval_s": root.sub("store", SECTIONS["store"]).number(
            "checkpoint_interval_s", 30.0, low=0.0, high=86_400.0, low_open=True)},
        "progress": _progress(root.sub("progress", SECTIONS["progress"])),
    }
    data.update(_delegated(root, base, files))
    _check_plain(data, source)
    return CampaignConfig(source=source, text=text, data=data, files=files)


def _delegated(root, base, files):
    """The chain's sections, checked by their own modules, stored as written.

    The design space needs the scene's box to be built; for validation any box
    will do, since its keys and ranges do not depend on it.
    """
    from campaign.search.design_space import DesignSpace
    from campaign.search.mutation import MutationSettings
    from campaign.search.objective import ObjectiveWeights
    from campaign.search.portfolio import Portfolio
    from campaign.search.stopping import RestartPolicy, stopping_from_mapping

    src = root.source
    out = {key: copy.deepcopy(root.raw(key)) for key in DELEGATED}
    out["design_space"] = _mapping(root, "design_space")
    out["initial"] = _mapping(root, "initial")
    raw_objective = root.raw("objective")
    out["objective"] = {"preset": raw_objective} if isinstance(raw_objective, str) else _mapping(root, "objective")
    # Normal forms, so that a changed field is named as such on --resume.
    if out["mutation"] is None or isinstance(out["mutation"], str):
        out["mutation"] = {} if out["mutation"] is None else {"mode": out["mutation"]}
    if out["restart"] is False:
        out["restart"] = None
    if out["portfolio"] is False:
        out["portfolio"] = None
    if not root.has("stopping"):
        raise root.error("stopping", "missing (at least 'steps', the step budget of each chain)")
    stopping_from_mapping(out["stopping"], src)
    space = DesignSpace.from_mapping(out["design_space"], (0.0, 1.0, 0.0, 1.0), src)
    if "file" in out["initial"]:
        out["initial"]["file"] = _read_file(root.sub("initial", {"file"}), "file", out["initial"]["file"], base, files)
    else:
        space.initial_design_from_mapping(out["initial"], src)
    MutationSettings.from_mapping(out["mutation"], src)
    ObjectiveWeights.from_mapping(out["objective"], src)
    RestartPolicy.from_mapping(out["restart"], src)
    Portfolio.from_mapping(out["portfolio"], src)
    return out


# -- sections ---------------------------------------------------------------
def _name(root, source):
    default = os.path.splitext(os.path.basename(source))[0] or "campaign"
    name = _string(root, "name", default)
    if not name or any(c in name for c in "/\\\0") or name.strip() != name:
        raise root.error("name", f"must be a plain non-empty name without slashes, got {name!r}")
    return name


def _chains(r, base, files):
    scenes = _file_list(r, "scenes", base, files)
    _no_bare_drawings(r)
    targets = _file_list(r, "targets", base, files)
    _drawings(targets, files)
    return {"scenes": scenes, "targets": targets, "replicas": r.integer("replicas", 1, low=1, high=10_000)}


def _no_bare_drawings(r):
    """A drawing listed as a target is named as such (it would otherwise fail as YAML)."""
    from campaign.search.drawn_targets import FORMATS

    value = r.raw("targets")
    for i, item in enumerate([value] if isinstance(value, str) else value if isinstance(value, list) else []):
        if isinstance(item, str) and os.path.splitext(item)[1].lower() in FORMATS:
            raise r.error(f"targets[{i}]", f"is a drawing ({item}); list a target file that names it: "
                          "'drawing: {file: NAME}' (docs/campaign.md, Target files)")


def _drawings(targets, files):
    """Keep the text of every drawing a target file names, so that it travels with the config."""
    from campaign.search.drawn_targets import read_drawing_text

    for path in targets:
        drawing = target_drawing(parse_yaml_text(files[path], path), path)
        if drawing is not None and drawing not in files:
            files[drawing] = read_drawing_text(drawing, path)


def target_drawing(data, path):
    """Absolute path of the drawing a parsed target file names, or None for a point list."""
    if not isinstance(data, dict) or "drawing" not in data:
        return None
    from campaign.search.drawn_targets import drawing_path

    return drawing_path(data["drawing"], path)


def _target_sha256(files, path):
    """Content hash of a target: its file's text, and that of the drawing it names."""
    text = files[path]
    drawing = target_drawing(parse_yaml_text(text, path), path)
    if drawing is None:
        return _sha256(text)  # the hash of point-list targets is what it always was
    return _sha256(_sha256(text) + _sha256(files[drawing]))


def _evaluation(r):
    return {
        "deadline_s": _optional_number(r, "deadline_s", low=0.0, high=86_400.0, low_open=True),
        "deadline_clock": r.choice("deadline_clock", DEADLINE_CLOCKS, "cpu"),
        "rest_overlap": r.choice("rest_overlap", REST_OVERLAP, "scene"),
        "kill_after_s": r.number("kill_after_s", 900.0, low=0.0, high=86_400.0, low_open=True),
        "verify_subcell": r.integer("verify_subcell", 2, low=0, high=3),
        "subcell": None if r.raw("subcell") is None else r.integer("subcell", low=0, high=3),
        "screen_margin": _optional_number(r, "screen_margin", low=0.0, high=100.0),
        "verify_deadline_s": r.number("verify_deadline_s", 600.0, low=0.0, high=86_400.0, low_open=True),
    }


def campaign_scene(config_data, scene):
    """``scene`` with the campaign's analysis overrides applied (``evaluation.rest_overlap`` and
    ``evaluation.subcell``): the scene every candidate is analysed in at the search fidelity.

    Parameters
    ----------
    config_data : dict
        The resolved campaign config (``CampaignConfig.data`` or the stored config JSON).
    scene : solver.Scene
    """
    evaluation = config_data.get("evaluation") or {}
    mode = evaluation.get("rest_overlap", "scene")
    if mode not in (None, "scene") and mode != scene.contact.rest_overlap:
        scene = scene.with_changes(contact={"rest_overlap": mode})
    if evaluation.get("subcell") is not None and evaluation["subcell"] != scene.fidelity.subcell:
        scene = scene.with_changes(fidelity={"subcell": int(evaluation["subcell"])})
    return scene


def _synthetic(r):
    return {
        "cost_s": r.number("cost_s", 0.0, low=0.0, high=3600.0),
        "jitter": r.number("jitter", 0.5, low=0.0, high=1.0),
        "work": r.choice("work", SYNTHETIC_WORK, "spin"),
        "fault": r.choice("fault", SYNTHETIC_FAULTS, "none"),
        "fault_fraction": r.number("fault_fraction", 0.0, low=0.0, high=1.0),
        "fault_sleep_s": r.number("fault_sleep_s", 3600.0, low=0.0, high=86_400.0),
    }


def _parallel(r):
    speculation = r.raw("speculation", "auto")
    if speculation != "auto":
        speculation = r.integer("speculation", low=1, high=10_000)
    master = r.raw("master_evaluates", "auto")
    if master != "auto":
        master = r.boolean("master_evaluates")
    prefetch = r.raw("prefetch", "auto")
    if prefetch != "auto":
        prefetch = r.integer("prefetch", low=1, high=64)
    scheduler = r.raw("dask_scheduler")
    if scheduler is not None and (not isinstance(scheduler, str) or not scheduler.strip()):
        raise r.error("dask_scheduler", "must be null (a cluster on this machine), a scheduler address such as "
                                        f"tcp://host:8786 or a scheduler file, got {scheduler!r}")
    return {"speculation": speculation, "master_evaluates": master, "prefetch": prefetch,
            "heartbeat_timeout_s": r.number("heartbeat_timeout_s", 30.0, low=1.0, high=86_400.0),
            "min_useful_share": r.number("min_useful_share", 0.8, low=0.0, high=1.0),
            "backend": r.choice("backend", BACKENDS, "builtin"), "dask_scheduler": scheduler}


def _breaker(r):
    return {
        "enabled": r.boolean("enabled", True),
        "window": r.integer("window", 50, low=1, high=1_000_000),
        "max_failure_fraction": r.number("max_failure_fraction", 0.95, low=0.0, high=1.0, low_open=True),
    }


def _progress(r):
    return {
        "mode": r.choice("mode", PROGRESS_MODES, "auto"),
        "log_interval_s": r.number("log_interval_s", 10.0, low=0.0, high=86_400.0, low_open=True),
    }


# -- field helpers ----------------------------------------------------------
def _string(r, key, default):
    if not r.has(key):
        return default
    value = r.raw(key)
    if not isinstance(value, str):
        raise r.error(key, f"must be a string, got {value!r}")
    return value


def _mapping(r, key):
    value = r.raw(key, {})
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise r.error(key, f"must be a mapping, got {type(value).__name__}")
    return value


def _optional_number(r, key, low=None, high=None, low_open=False, default=None):
    if r.raw(key) is None:
        return default
    return r.number(key, low=low, high=high, low_open=low_open)


def _file_list(r, key, base, files):
    if not r.has(key):
        raise r.error(key, "missing (a list of YAML files)")
    value = r.raw(key)
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value:
        raise r.error(key, f"must be a non-empty list of file names, got {value!r}")
    # Repeats are refused before any file is parsed: a list that names one file
    # 100,000 times is refused at once, not after parsing it 100,000 times.
    first = {}
    for i, item in enumerate(value):
        path = _resolve_path(r, f"{key}[{i}]", item, base)
        if path in first:
            raise r.error(f"{key}[{i}]", f"lists the same file as {r.field(key)}[{first[path]}] ({path})")
        first[path] = i
    return [_read_file(r, f"{key}[{i}]", item, base, files) for i, item in enumerate(value)]


def _resolve_path(r, key, value, base):
    """``value`` as a normalised path against ``base`` (no file is read)."""
    if not isinstance(value, str) or not value:
        raise r.error(key, f"must be a file name, got {value!r}")
    return os.path.normpath(os.path.join(base, os.path.expanduser(value)))


def _read_file(r, key, value, base, files):
    """Resolve ``value`` against ``base``, check it parses as YAML, keep its text."""
    path = _resolve_path(r, key, value, base)
    if not os.path.isfile(path):
        raise r.error(key, f"file not found: {path}")
    load_yaml_file(path)  # raises InputError naming that file
    with open(path, encoding="utf-8") as fh:
        files[path] = fh.read()
    return path


def _check_plain(data, source):
    """The resolved config must round-trip through JSON (it is hashed and stored)."""
    try:
        canonical_json(data)
    except (TypeError, ValueError) as err:
        raise InputError("document", f"holds a value that is not plain data ({err})", source) from None


def _get(data, dotted):
    for part in dotted.split("."):
        data = data[part]
    return data


def _set(data, dotted, value):
    parts = dotted.split(".")
    for part in parts[:-1]:
        data = data.setdefault(part, {})
    data[parts[-1]] = value


def _sha256(text):
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


# -- what the chains are built from -------------------------------------------
#: Keys of a scene file's ``design_space`` section -> DesignSpace keys.
SCENE_SPACE_KEYS = {"grid": "grid", "radius": "radius", "factor": "factor", "load": "load"}


@dataclass(frozen=True)
class ChainSettings:
    """Everything a chain is built from, per scene where it depends on the scene.

    Attributes
    ----------
    spaces, initial : list
        DesignSpace and initial Design of each scene.
    targets : list of TargetPath
    mutation : MutationSettings
    stopping : StoppingRule
    restart : RestartPolicy or None
    portfolio : Portfolio or None
    """

    spaces: list
    initial: list
    targets: list
    mutation: object
    stopping: object
    restart: object
    portfolio: object = None


def chain_settings(config):
    """Build the design spaces, initial designs and chain rules of ``config``.

    Raises
    ------
    InputError
        Naming the field and file (campaign or scene) of any problem.
    """
    import solver
    from campaign.search.mutation import MutationSettings
    from campaign.search.portfolio import Portfolio
    from campaign.search.stopping import RestartPolicy, stopping_from_mapping

    d, src = config.data, config.source
    spaces, initial = [], []
    for path in d["chains"]["scenes"]:
        scene = solver.Scene.from_mapping(config.parsed_file(path), source=path)
        space = space_for_scene(scene, d["design_space"], path, src)
        spaces.append(space)
        initial.append(_initial_design(config, space, anchor_points(scene)))
    return ChainSettings(
        spaces, initial, [load_target(config, p) for p in d["chains"]["targets"]],
        MutationSettings.from_mapping(d["mutation"], src),
        stopping_from_mapping(d["stopping"], src), RestartPolicy.from_mapping(d["restart"], src),
        Portfolio.from_mapping(d.get("portfolio"), src),
    )


def space_for_scene(scene, overrides, scene_source=None, source=None):
    """The design space of a scene: its node bounding box, the scene file's
    ``design_space`` section, then the campaign's ``design_space`` on top."""
    from campaign.search.design_space import DesignSpace

    x0, y0, x1, y1 = scene.mesh.bounds
    from_scene = {}
    for key, value in (scene.extra.get("design_space") or {}).items():
        if key not in SCENE_SPACE_KEYS:
            raise InputError(f"design_space.{key}", f"unknown key (allowed: {', '.join(SCENE_SPACE_KEYS)})",
                             scene_source)
        from_scene[SCENE_SPACE_KEYS[key]] = value
    DesignSpace.from_mapping(from_scene, (x0, x1, y0, y1), scene_source)  # errors name the scene file
    return DesignSpace.from_mapping({**from_scene, **overrides}, (x0, x1, y0, y1), source)


def load_target(config, path):
    """The TargetPath of a target file listed in ``config`` (named by its stem).

    A drawn target reads its drawing from the texts carried by ``config``
    (kept there by :func:`resolve`), so workers never touch the disk for it.
    """
    from campaign.search.targets import TargetPath

    stem = os.path.splitext(os.path.basename(path))[0]
    return TargetPath.from_mapping(config.parsed_file(path), source=path, name=stem, files=config.files)


def anchor_points(scene):
    """Positions (mm) the initial design keeps in material: both ports and every supported node."""
    from solver.inputs.scene import support_mask

    nodes = scene.mesh.nodes
    fixed = support_mask(scene).any(axis=1)
    return np.vstack([nodes[[scene.input_node, scene.output_node]], nodes[fixed]])


def _initial_design(config, space, keep_clear=None):
    from solver.inputs.design import Design

    spec = config.data["initial"]
    if "file" not in spec:
        return space.initial_design_from_mapping(spec, config.source, keep_clear=keep_clear)
    path = spec["file"]
    design = Design.from_mapping(config.parsed_file(path), source=path)
    space.check(design, path)
    return design
