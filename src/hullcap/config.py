"""Run configuration: every parameter of ``hullcap run`` in one TOML file, and ``hullcap config``.

Sections: ``[run]`` (method, seed, voxel size, initial joints, which stages), ``[search]`` (the
annealed particle filter, :class:`hullcap.track.apf.APFConfig`), ``[tracking]`` (per-frame
choices, :class:`hullcap.track.options.TrackOptions`), ``[surface]``
(:class:`hullcap.surface.stage.SurfaceOptions`). Each parameter is documented on its dataclass.

Every tree that enters (a TOML file, a library caller's dict, the command line's overrides) is
checked here before any work: unknown sections and keys, and each value's type (from the
dataclass field's annotation, for [run] from its default) and range (:data:`RANGES`, rules of
:mod:`hullcap.rules`). All violations of a tree are reported in one :class:`HullcapError` that
names the file, the [section] and key, the value found and what is expected.
"""

from __future__ import annotations

import argparse
import difflib
import math
import tomllib
import typing
from dataclasses import asdict, fields
from functools import cache
from pathlib import Path

import numpy as np

from .carve import DEFAULT_TOLERANCE_PX
from .errors import HullcapError
from .rules import JOINTS, SEED, TOLERANCE_PX, VOXEL_SIZE, Invalid, Rule, between, choice, key_name, numbers_list, show
from .surface.stage import SurfaceOptions
from .track.apf import METHODS, OUTPUTS, APFConfig
from .track.options import TrackOptions

#: config sections -> the dataclass that holds their parameters
SECTIONS = {"search": APFConfig, "tracking": TrackOptions, "surface": SurfaceOptions}
#: keys of a dataclass that the run sets for every section ([run]), not configurable per section
RUN_OWNED = ("method", "seed")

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
        "checkpoint_every": between(1, 1_000_000_000),
    },
    "surface": {
        "alpha": between(0.0, 1e6, lo_open=True),
        "iterations": between(0, 1000),  # 0: the skinned surface, no deformation
    },
}


def default_config() -> dict:
    """Every parameter with its default, by section (what ``hullcap config --default`` prints)."""
    cfg = {"run": {"method": "apf-lm", "seed": 0, "voxel_size": 0.01, "tolerance_px": DEFAULT_TOLERANCE_PX, "init_joints": "auto",
                   "surface": True, "report": True, "exports": True}}
    for name, cls in SECTIONS.items():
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
    kinds = {bool: "bool", int: "int", float: "float", str: "str", np.ndarray: "floats"}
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
    """{section: {key: Rule}} of every configurable parameter: the dataclass fields (less the
    run-owned ``method`` and ``seed``) and [run]'s keys."""
    out = {"run": {k: _rule("run", k, type(v)) for k, v in default_config()["run"].items()}}
    for name, cls in SECTIONS.items():
        hints = typing.get_type_hints(cls)
        out[name] = {f.name: _rule(name, f.name, hints[f.name]) for f in fields(cls) if f.name not in RUN_OWNED}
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
    k = s["n_combinations"] if r["method"] == "apf-lm" else 0
    if s["n_particles"] - k < 2:
        return [f"[search] n_particles = {s['n_particles']}: expected at least {2 + k} (2 diffused particles "
                f"beside n_combinations = {k} of method {show(r['method'])})"]
    problems = []
    made = {"search": lambda v: APFConfig(**v, method=r["method"], seed=r["seed"]).validate(),
            "tracking": lambda v: TrackOptions(**v).validate(), "surface": lambda v: SurfaceOptions(**v)}
    for sec, make in made.items():
        try:
            make(cfg[sec])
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
    passed on as is), and the checks across keys redone with them."""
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
    import tomli_w

    head = "# hullcap run configuration: every parameter with its default.\n# hullcap run TAKE --out OUT --config THIS_FILE\n\n"
    return head + tomli_w.dumps(cfg)



def configure_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--default", action="store_true", help="print every parameter with its default (TOML)")
    p.add_argument("file", nargs="?", help="a config file to check: every wrong section, key or value is reported "
                                           "(exit 2); a valid one is printed merged with the defaults")


def cli_main(args: argparse.Namespace) -> int:
    if not args.default and not args.file:
        raise HullcapError("hullcap config: give --default or a config file to check")
    print(config_toml(load_config(None if args.default else args.file)), end="")
    return 0
