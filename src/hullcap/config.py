"""Run configuration: every parameter of ``hullcap run`` in one TOML file, and ``hullcap config``.

Sections: ``[run]`` (method, seed, voxel size, initial joints, which stages), ``[search]`` (the
annealed particle filter, :class:`hullcap.track.apf.APFConfig`), ``[tracking]`` (per-frame
choices, :class:`hullcap.track.pipeline.TrackOptions`), ``[surface]``
(:class:`hullcap.surface.stage.SurfaceOptions`). Each parameter is documented on its dataclass.
"""

from __future__ import annotations

import argparse
import tomllib
from dataclasses import asdict, fields
from pathlib import Path

from .errors import HullcapError
from .surface.stage import SurfaceOptions
from .track.apf import APFConfig
from .carve import DEFAULT_TOLERANCE_PX
from .track.pipeline import TrackOptions

#: config sections -> the dataclass that holds their parameters
SECTIONS = {"search": APFConfig, "tracking": TrackOptions, "surface": SurfaceOptions}


def default_config() -> dict:
    """Every parameter with its default, by section (what ``hullcap config --default`` prints)."""
    cfg = {"run": {"method": "apf-lm", "seed": 0, "voxel_size": 0.01, "tolerance_px": DEFAULT_TOLERANCE_PX, "init_joints": "auto",
                   "surface": True, "report": True, "exports": True}}
    for name, cls in SECTIONS.items():
        # method and seed are the run's ([run]), not repeated per section
        cfg[name] = {k: v for k, v in asdict(cls()).items()
                     if v is not None and not isinstance(v, (list, tuple)) and k not in ("method", "seed")}
    return cfg


def load_config(path: str | Path | None) -> dict:
    """The defaults updated by a TOML file; unknown sections or keys are errors naming the file."""
    cfg = default_config()
    if path is None:
        return cfg
    path = Path(path)
    try:
        user = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise HullcapError(f"{path}: config file is missing") from None
    except tomllib.TOMLDecodeError as exc:
        raise HullcapError(f"{path}: not valid TOML ({exc})") from None
    allowed = {"run": set(cfg["run"])} | {n: {f.name for f in fields(c)} - {"method", "seed"}
                                          for n, c in SECTIONS.items()}
    for sec, vals in user.items():
        if sec not in allowed or not isinstance(vals, dict):
            raise HullcapError(f"{path}: unknown section [{sec}] (sections: {', '.join(allowed)})")
        bad = set(vals) - allowed[sec]
        if bad:
            raise HullcapError(f"{path}: unknown key(s) in [{sec}]: {', '.join(sorted(bad))}")
        cfg.setdefault(sec, {}).update(vals)
    return cfg


def config_toml(cfg: dict) -> str:
    import tomli_w

    head = "# hullcap run configuration: every parameter with its default.\n# hullcap run TAKE --out OUT --config THIS_FILE\n\n"
    return head + tomli_w.dumps(cfg)



def configure_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--default", action="store_true", help="print every parameter with its default (TOML)")
    p.add_argument("file", nargs="?", help="a config file to check; prints it merged with the defaults")


def cli_main(args: argparse.Namespace) -> int:
    if not args.default and not args.file:
        raise HullcapError("hullcap config: give --default or a config file to check")
    print(config_toml(load_config(None if args.default else args.file)), end="")
    return 0
