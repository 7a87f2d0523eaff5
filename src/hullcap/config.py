"""Run configuration: every parameter of ``hullcap run`` in one TOML file, and ``hullcap config``.

Sections: ``[run]`` (method, seed, initial joints, which stages), ``[carve]`` (the visual hulls,
:class:`hullcap.carve.options.CarveOptions`), ``[template]`` (the segmented template,
:func:`hullcap.template.build_template`), ``[search]`` (the annealed particle filter,
:class:`hullcap.track.apf.APFConfig`), ``[tracking]`` (per-frame choices,
:class:`hullcap.track.options.TrackOptions`), ``[surface]``
(:class:`hullcap.surface.stage.SurfaceOptions`). Each parameter is documented on its dataclass
or function. ``hullcap run`` and ``batch`` read the tree, and so do ``hullcap carve``,
``template`` and ``track`` given ``--config`` (each the sections of its stages, see
:func:`config_toml`); their command-line options override the file.

The one precedence: ``voxel_size`` and ``tolerance_px`` belong to [carve]; [run] keeps them too
(older files set them there), and [run]'s value wins over [carve]'s where it is not the default
(:func:`carving`).

Every tree that enters (a TOML file, a library caller's dict, the command line's overrides) is
checked here before any work: unknown sections and keys, and each value's type (from the
dataclass field's annotation, for [run] and [template] from its default) and range
(:data:`RANGES`, rules of :mod:`hullcap.rules`). All violations of a tree are reported in one
:class:`HullcapError` that names the file, the [section] and key, the value found and what is
expected.
"""

from __future__ import annotations

import difflib
import inspect
import math
import tomllib
import typing
import warnings
from dataclasses import asdict, fields
from functools import cache
from pathlib import Path

import numpy as np

from .carve import DEFAULT_TOLERANCE_PX, SCENE_DEFAULTS, CarveOptions
from .errors import HullcapError, HullcapWarning
from .rules import JOINTS, SEED, SUBJECT_HEIGHT, TOLERANCE_PX, VOXEL_SIZE, Invalid, Rule, between, choice, key_name, numbers_list, show
from .surface.stage import SurfaceOptions
from .track.apf import METHODS, OUTPUTS, APFConfig
from .track.options import TrackOptions

#: config sections -> the dataclass that holds their parameters ([run] and [template] have none)
SECTIONS = {"carve": CarveOptions, "search": APFConfig, "tracking": TrackOptions, "surface": SurfaceOptions}
#: keys of a dataclass that the run sets for every section ([run]), not configurable per section
RUN_OWNED = ("method", "seed")
#: [carve] keys that [run] holds too: there they win over [carve]'s when not the default (:func:`carving`)
CARVE_IN_RUN = ("voxel_size", "tolerance_px")
#: [carve] keys of the scene around the subject (:mod:`hullcap.carve.scene`) that ``run``, ``batch``
#: and ``track`` read too (:func:`scene_options`)
SCENE_KEYS = ("volume", "floor", "floor_margin", "single_subject", "subject_gap", "static", "static_fraction",
              "static_frames")
#: [template]'s keys: the :func:`hullcap.template.build_template` arguments a user sets (their
#: defaults are that function's)
TEMPLATE_KEYS = ("segmentation", "target_vertices", "subject_height")
#: the [carve] keys that are :func:`hullcap.template.build_template`'s own arguments (voxels,
#: misses, tolerance), not ``carve_options``
_TEMPLATE_OWN = ("voxel_size", "max_misses", "tolerance_px")
#: what ``hullcap run``, ``batch`` and ``track`` read of the sections of the stages they run inside
#: with their own settings: a value there that differs from the default is named in a warning
#: (:func:`warn_unread`)
INNER_READS = {"carve": CARVE_IN_RUN + SCENE_KEYS, "template": ("subject_height",)}

#: The accepted range of every parameter that is not a boolean (its type comes from the dataclass
#: field's annotation, for [run] from its default): a :class:`hullcap.rules.Rule` or the keywords
#: of one. Counts are at least 1 and bounded (memory, int64); fractions and probabilities lie in
#: [0, 1]; lengths and scales are finite and positive; upper bounds sit far above any useful value.
RANGES: dict[str, dict[str, Rule | dict]] = {
    "run": {
        "method": choice(*METHODS),
        "seed": SEED,
        "voxel_size": VOXEL_SIZE,
        "tolerance_px": TOLERANCE_PX,
        "init_joints": JOINTS,
    },
    "carve": {
        "voxel_size": VOXEL_SIZE,
        "max_misses": between(0, 1000),  # at most the cameras - 2 (checked against the rig when carving)
        "unseen": choice("keep", "carve"),
        "min_views": between(0, 1000),
        "min_component_fraction": between(0.0, 1.0),
        "min_component_voxels": between(0, 2**31),
        "levels": between(0, 12),
        "z_range": {"kind": "floats", "length": 2, "lo": -1000.0, "hi": 1000.0, "unit": "metres"},  # lo < hi below
        "tolerance_px": TOLERANCE_PX,
        # x0 < x1, y0 < y1, z0 < z1 checked by CarveOptions (hullcap.carve.options.check_volume)
        "volume": {"kind": "floats", "length": 6, "lo": -1e4, "hi": 1e4, "unit": "metres"},
        "floor_margin": between(0.0, 100.0, unit="metres"),
        "subject_gap": between(0.0, 100.0, lo_open=True, unit="metres"),
        "static_fraction": between(0.0, 1.0, lo_open=True),
        "static_frames": between(2, 100_000),
    },
    "template": {
        "segmentation": choice("auto", "bones", "geodesic", "planes"),
        "target_vertices": between(100, 10_000_000),
        "subject_height": SUBJECT_HEIGHT,  # 0: the hull's height (the subject standing upright)
    },
    "search": {
        "n_layers": between(1, 1000),
        # at least 2 diffused particles beside the combinations (checked across keys below)
        "n_particles": between(2, 100_000),
        "survival": between(0.0, 1.0, lo_open=True, hi_open=True),
        "std_translation": between(0.0, 1.0, unit="metres"),
        "std_root_rotation": between(0.0, math.tau, unit="radians"),
        "std_joint": between(0.0, math.tau, unit="radians"),
        "std_scale": numbers_list(42, 0.0, 100.0),  # one multiplier per DOF of the skeleton
        "shrink": between(0.0, 1.0, lo_open=True),
        "n_combinations": between(0, 2),
        "fit_iterations": between(1, 10_000),
        "output": choice(*OUTPUTS),
        "collision_threshold": between(0.0, None, inf=True),  # a fraction; inf turns the test off
    },
    "tracking": {
        "label_pose": choice("best", "prediction", "previous"),
        "label_damping": between(0.0, 1.0),  # 0: the pose of t-1, 1: full constant velocity
        "labels_from": choice("voxels", "vertices"),
        "prediction_damping": between(0.0, 1.0),
        "icp": choice("segments", "articulated", "none"),
        "icp_rounds": between(1, 100),
        "relabel_layers": between(1, 1000),
        "relabel_std": between(0.0, 100.0, lo_open=True),
        "rescue_jump": between(1.0, 1000.0, lo_open=True, off=0.0),
        "rescue_std": between(0.0, 100.0, lo_open=True),
        "rescue_window": between(3, 1_000_000),
        "backward_below": between(0.0, 1.0, lo_open=True),
        "backward_lead": between(0, 1_000_000),
        "sample_rate": between(0.0, 1.0, lo_open=True),
        "collision_rate": between(0.0, 1.0, lo_open=True),
        "recover_outside": between(0.0, 1.0),  # fractions of a segment / of the hull
        "recover_unexplained": between(0.0, 1.0),
        "recover_skip_below": between(0.0, 1.0, unit="metres"),
        "phantom_m": between(0.0, 1.0, lo_open=True, unit="metres"),
        "views_min_phantom": between(0.0, 1.0),
        "silhouette": between(0.0, 1000.0, unit="metres"),
        "checkpoint_every": between(1, 1_000_000_000),
    },
    "surface": {
        "alpha": between(0.0, 1e6, lo_open=True),
        "iterations": between(0, 1000),  # 0: the skinned surface, no deformation
        "refactor_every": between(1, 1000),
        "cg_steps": between(1, 1000),
    },
}


def default_config() -> dict:
    """Every parameter with its default, by section (what ``hullcap config --default`` prints).

    Returns
    -------
    dict
        {section: {key: value}}: [run], [carve] (the take-level carving, whose tolerance is
        :data:`~hullcap.carve.DEFAULT_TOLERANCE_PX`; ``levels`` None, automatic, is left out as
        TOML has no null), [template], [search], [tracking], [surface].
    """
    from .template import build_template

    cfg = {"run": {"method": "apf-lm", "seed": 0, "voxel_size": 0.01, "tolerance_px": DEFAULT_TOLERANCE_PX, "init_joints": "auto",
                   "surface": True, "report": True, "exports": True}}
    carve = asdict(CarveOptions(tolerance_px=DEFAULT_TOLERANCE_PX, **SCENE_DEFAULTS))
    cfg["carve"] = {k: list(v) if isinstance(v, tuple) else v for k, v in carve.items() if v is not None}
    params = inspect.signature(build_template).parameters
    cfg["template"] = {k: params[k].default for k in TEMPLATE_KEYS}
    for name, cls in SECTIONS.items():
        if name == "carve":
            continue
        # method and seed are the run's ([run]), not repeated per section
        cfg[name] = {k: v for k, v in asdict(cls()).items()
                     if v is not None and not isinstance(v, (list, tuple)) and k not in RUN_OWNED}
    return cfg


# =========================================================================== the schema

def _kind(tp) -> tuple[str, bool]:
    """(rule kind, None allowed) of a type annotation: bool, int, float, str, an array (a list of
    numbers), each optionally ``| None``."""
    args = typing.get_args(tp)
    optional = type(None) in args
    base = next((a for a in args if a is not type(None)), tp) if args else tp
    kinds = {bool: "bool", int: "int", float: "float", str: "str", np.ndarray: "floats", tuple: "floats"}
    if base not in kinds:
        raise TypeError(f"config: no rule for a parameter of type {tp}")
    return kinds[base], optional


def _rule(section: str, key: str, tp) -> Rule:
    kind, optional = _kind(tp)
    spec = RANGES[section].get(key)
    if kind == "bool":
        return Rule("bool", optional=optional)
    if spec is None:
        raise KeyError(f"config: [{section}] {key} has no range in hullcap.config.RANGES")
    if isinstance(spec, Rule):
        return spec
    spec = dict(spec)
    given = spec.pop("kind", kind)
    if given != kind and not (kind == "str" and given in ("choice", "joints")):
        raise TypeError(f"config: [{section}] {key} is {tp} but its range is for {given}")
    return Rule(given, optional=optional, **spec)


@cache
def schema() -> dict[str, dict[str, Rule]]:
    """{section: {key: Rule}} of every configurable parameter, in :func:`default_config`'s order:
    the dataclass fields (less the run-owned ``method`` and ``seed``), [run]'s and [template]'s keys."""
    out = {}
    for name, vals in default_config().items():
        if name in SECTIONS:
            hints = typing.get_type_hints(SECTIONS[name])
            out[name] = {f.name: _rule(name, f.name, hints[f.name]) for f in fields(SECTIONS[name])
                         if f.name not in RUN_OWNED}
        else:
            out[name] = {k: _rule(name, k, type(v)) for k, v in vals.items()}
    return out


def option_type(section: str, key: str, name: str | None = None):
    """The argparse ``type=`` of a command-line option that sets [section] key: the same rule."""
    return schema()[section][key].argtype(name or key)


# =========================================================================== the validator

def _problem(where: str, value, rule: Rule, name: str, exc: Invalid) -> str:
    hint = f" {exc.hint}" if exc.hint else ""
    return f"{where} = {show(value)}: expected {rule.expected(name)}{hint}"


def _did_you_mean(name, known) -> str:
    near = difflib.get_close_matches(str(name), [str(k) for k in known], n=1)
    return f" (did you mean {near[0]}?)" if near else ""


def _where(sec, key=None) -> str:
    return f"[{key_name(sec)}]" + ("" if key is None else f" {key_name(key)}")


def _check_sections(user: dict) -> tuple[dict, list[str]]:
    """(the checked values by section, the violations) of a user's tree."""
    sch = schema()
    checked: dict[str, dict] = {}
    problems: list[str] = []
    for sec, vals in user.items():
        if sec not in sch:
            problems.append(f"unknown section {_where(sec)}{_did_you_mean(sec, sch)} (sections: {', '.join(sch)})")
            continue
        if not isinstance(vals, dict):
            problems.append(f"{key_name(sec)} = {show(vals)}: expected a [{sec}] table")
            continue
        bad = [k for k in vals if k not in sch[sec]]
        if bad:
            problems.append(f"unknown key(s) in [{sec}]: "
                            + ", ".join(f"{key_name(k)}{_did_you_mean(k, sch[sec])}" for k in sorted(map(str, bad))))
        out = checked.setdefault(sec, {})
        for k, v in vals.items():
            if k in sch[sec]:
                try:
                    out[k] = sch[sec][k].coerce(v)
                except Invalid as exc:
                    problems.append(_problem(f"[{sec}] {k}", v, sch[sec][k], k, exc))
    return checked, problems


def _cross_checks(cfg: dict) -> list[str]:
    """The checks across keys, on a merged tree whose every value passed its own rule; then the
    dataclasses' own ``validate()``, so that what passes here also passes where it is used."""
    r, s = cfg["run"], cfg["search"]
    z = cfg.get("carve", {}).get("z_range", (0.0, 1.0))
    if not z[0] < z[1]:
        return [f"[carve] z_range = {show(z)}: expected two heights lo < hi (metres)"]
    k = s["n_combinations"] if r["method"] == "apf-lm" else 0
    if s["n_particles"] - k < 2:
        return [f"[search] n_particles = {s['n_particles']}: expected at least {2 + k} (2 diffused particles "
                f"beside n_combinations = {k} of method {show(r['method'])})"]
    problems = []
    made = {"carve": lambda v: CarveOptions(**_carve_fields(v)),
            "search": lambda v: APFConfig(**v, method=r["method"], seed=r["seed"]).validate(),
            "tracking": lambda v: TrackOptions(**v).validate(), "surface": lambda v: SurfaceOptions(**v)}
    for sec, make in made.items():
        try:
            make(cfg.get(sec, default_config()[sec]))
        except HullcapError as exc:
            problems.append(f"[{sec}]: {exc}")
    return problems


def config_tree(user: dict | None, source: str = "config") -> dict:
    """The defaults updated by ``user``'s sections ({section: {key: value}}), every value checked
    against :func:`schema` (type and range) and across keys; ``source`` (the file, or "config")
    starts the message. Raises one :class:`HullcapError` listing every violation ("; "). Values
    are passed on as given (an int for a float key stays an int), except that numpy integers
    and booleans become Python ones and an integral float for an integer key that integer."""
    if user is None:
        user = {}
    if not isinstance(user, dict):
        raise HullcapError(f"{source}: expected a table of sections ([run], [search], ...), got {show(user)}")
    checked, problems = _check_sections(user)
    cfg = default_config()
    for sec, vals in checked.items():
        cfg[sec].update(vals)
    if not problems:
        problems = _cross_checks(cfg)
    if problems:
        raise HullcapError(f"{source}: " + "; ".join(problems))
    return cfg


def run_settings(cfg: dict, source: str = "arguments", **given) -> dict:
    """``cfg["run"]`` (of a :func:`config_tree`) with the arguments ``given`` that are not None
    (``seed``, ``method``, ``init_joints``: what the command line overrides) applied, each checked
    by its [run] rule (an ``init_joints`` that is neither text nor a path, e.g. an array, is
    passed on as is), and the checks across keys redone with them; its ``voxel_size`` and
    ``tolerance_px`` are the run's carving (:func:`carving`)."""
    sch = schema()["run"]
    r = dict(cfg["run"])
    problems = []
    for k, v in given.items():
        if v is None:
            continue
        if k == "init_joints" and not isinstance(v, (str, Path)):
            r[k] = v
            continue
        try:
            r[k] = sch[k].coerce(v)
        except Invalid as exc:
            problems.append(_problem(k, v, sch[k], k, exc))
    if not problems:
        problems = _cross_checks({**cfg, "run": r})
    if problems:
        raise HullcapError(f"{source}: " + "; ".join(problems))
    c = carving({**cfg, "run": r})
    r.update({k: c[k] for k in CARVE_IN_RUN})
    return r


def load_config(path: str | Path | None) -> dict:
    """The defaults updated by a TOML file, every section, key and value checked
    (:func:`config_tree`): one error naming the file lists every violation."""
    if path is None:
        return default_config()
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise HullcapError(f"{path}: config file is missing") from None
    except UnicodeDecodeError as exc:
        raise HullcapError(f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise HullcapError(f"{path}: cannot read the config file ({exc.strerror or exc})") from None
    try:
        user = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise HullcapError(f"{path}: not valid TOML ({exc})") from None
    except ValueError as exc:  # what tomllib lets through, e.g. an integer of over 4300 digits
        raise HullcapError(f"{path}: not valid TOML ({exc})") from None
    return config_tree(user, str(path))


def config_toml(cfg: dict) -> str:
    """``cfg`` as the TOML text ``hullcap config`` prints, under a comment that says which command
    reads it and the one precedence."""
    import tomli_w

    head = ("# hullcap configuration: every parameter with its default; command-line options override it.\n"
            "# hullcap run TAKE --out OUT --config THIS_FILE (and batch): [run], [search], [tracking], [surface]\n"
            "# hullcap carve --config THIS_FILE: [carve]\n"
            "# hullcap template --config THIS_FILE: [carve] (tolerance_px as run's; max_misses, when set),\n"
            "#   [template], [run] seed\n"
            "# hullcap track --config THIS_FILE: [search], [tracking], [run] method, seed, init_joints,\n"
            "#   [template] subject_height (run and batch read it too)\n"
            "# run, batch and track carve with [carve] voxel_size and tolerance_px; [run] voxel_size and\n"
            "# tolerance_px (where older files set them) win over [carve]'s when not the default.\n"
            "# run, batch and track warn of the [carve] and [template] values they do not use.\n\n")
    return head + tomli_w.dumps(cfg)


def config_text(path: str | Path | None) -> str:
    """What ``hullcap config`` prints: the defaults (``path`` None) or the file ``path`` checked
    (:func:`load_config`) and merged with them, as TOML (:func:`config_toml`)."""
    return config_toml(load_config(path))


# =========================================================================== the commands' settings

def carving(cfg: dict) -> dict:
    """The carving of a config tree: [carve], with [run]'s ``voxel_size`` and ``tolerance_px``
    where they differ from the default (the one precedence: [run] held them first)."""
    c = dict(cfg.get("carve", default_config()["carve"]))
    default = default_config()["run"]
    for k in CARVE_IN_RUN:
        if k in cfg["run"] and cfg["run"][k] != default[k]:
            c[k] = cfg["run"][k]
    return c


def _carve_fields(c: dict) -> dict:
    """[carve] values as :class:`~hullcap.carve.options.CarveOptions` fields (``z_range`` and
    ``volume`` tuples)."""
    return {k: tuple(v) if k in ("z_range", "volume") and v is not None else v for k, v in c.items()}


def scene_options(cfg: dict) -> dict:
    """The [carve] values of :data:`SCENE_KEYS` in ``cfg`` (the capture volume, floor, one subject
    and static scenery) that differ from the default, as CarveOptions fields: what ``run``,
    ``batch`` and ``track`` pass on to every carve (:func:`hullcap.track.run.track_take`'s
    ``carve_options``)."""
    default = default_config()["carve"]
    c = _carve_fields(cfg.get("carve", {}))
    return {k: c[k] for k in SCENE_KEYS if k in c and c[k] != default.get(k)}


def _source(config) -> str:
    return str(config) if isinstance(config, (str, Path)) else "config"


def command_tree(config) -> dict:
    """A checked config tree from ``config``: None (the defaults), a TOML file's path
    (:func:`load_config`) or a tree ({section: {key: value}}, :func:`config_tree`)."""
    if config is None:
        return default_config()
    if isinstance(config, (str, Path)):
        return load_config(config)
    return config_tree(config, "config")


def warn_unread(cfg: dict, command: str, source: str = "config") -> None:
    """A :class:`~hullcap.errors.HullcapWarning` naming the [carve] and [template] values of
    ``cfg`` that differ from the default and that ``hullcap command`` (run, batch or track) does
    not use (:data:`INNER_READS`): its template and hulls are carved with its own settings."""
    default = default_config()
    unread = [f"[{sec}] {k}" for sec, keys in INNER_READS.items() for k, v in cfg.get(sec, {}).items()
              if k not in keys and v != default[sec].get(k)]
    if unread:
        warnings.warn(f"{source}: hullcap {command} does not use {', '.join(unread)} (they are hullcap "
                      "carve's and template's)", HullcapWarning, stacklevel=2)


def carve_settings(config=None, **given) -> CarveOptions:
    """The options of ``hullcap carve``: the carving of ``config`` (:func:`command_tree`,
    :func:`carving`) with ``given`` (CarveOptions fields the command line gave) over it.

    Returns
    -------
    hullcap.carve.options.CarveOptions
    """
    cfg = command_tree(config)
    return CarveOptions(**_carve_fields({**carving(cfg), **given}))


def template_settings(config=None, **given) -> dict:
    """The keywords of :func:`hullcap.template.build_template` for ``hullcap template``: the
    carving (:func:`carving`: voxels and tolerance as ``hullcap run``'s; misses None, decided from
    the masks as a run decides them, unless [carve] max_misses is set; the other [carve] settings
    as ``carve_options``), [template], [run] seed, with ``given`` (the command line's, by keyword)
    over them."""
    cfg = command_tree(config)
    c = carving(cfg)
    misses = c["max_misses"] if c["max_misses"] != default_config()["carve"]["max_misses"] else None
    kw = {"voxel_size": c["voxel_size"], "max_misses": misses, "tolerance_px": c["tolerance_px"],
          "seed": cfg["run"]["seed"], **cfg["template"],
          "carve_options": _carve_fields({k: v for k, v in c.items() if k not in _TEMPLATE_OWN})}
    return {**kw, **given}


#: the command-line keywords of ``hullcap track`` that set a dataclass field, by section
TRACK_GIVEN = {"search": ("n_particles", "n_layers"), "tracking": ("icp", "recover", "backward", "feedback")}


def track_settings(config=None, **given) -> dict:
    """The keywords of :func:`hullcap.track.run.track_take` for ``hullcap track``: [run] method,
    seed and init_joints, the carving's voxel size and tolerance (:func:`carving`) and its scene
    (``carve_options``, :func:`scene_options`; a given ``carve_options`` goes over it), [template]
    subject_height, [search] as
    ``config`` (an :class:`~hullcap.track.apf.APFConfig`) and [tracking] as ``options``, with
    ``given`` (the command line's: those keywords, and the fields of :data:`TRACK_GIVEN`) over them."""
    cfg = command_tree(config)
    warn_unread(cfg, "track", _source(config))
    c = carving(cfg)
    part = {sec: {k: given.pop(k) for k in keys if k in given} for sec, keys in TRACK_GIVEN.items()}
    r = cfg["run"]
    kw = {"method": r["method"], "seed": r["seed"], "init_joints": r["init_joints"], "voxel_size": c["voxel_size"],
          "tolerance_px": c["tolerance_px"], "subject_height": cfg["template"]["subject_height"],
          "carve_options": {**scene_options(cfg), **given.pop("carve_options", {})}, **given}
    return {**kw, "config": APFConfig(**{**cfg["search"], **part["search"]}),
            "options": TrackOptions(**{**cfg["tracking"], **part["tracking"]})}
