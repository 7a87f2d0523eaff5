"""The ``hullcap`` command package (``hullcap.cli``): every command's help, and one options tree.

``hullcap carve``, ``template`` and ``track`` take ``--config FILE`` as ``hullcap run`` does: the
file's [carve] / [template] / [search] / [tracking] (and [run] method, seed, init_joints) values
are their defaults, an option given on the command line overrides them, and without a file they
run exactly as before. A bad value is one exit-2 error naming the file, the section and the key.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hullcap.carve import CarveOptions, Hull
from hullcap.carve.options import SCENE_DEFAULTS
from hullcap.cli import COMMANDS, build_parser, main
from hullcap.config import (
    carve_settings,
    carving,
    config_toml,
    default_config,
    load_config,
    run_settings,
    template_settings,
    track_settings,
    warn_unread,
)
from hullcap.demo import demo_clip_path
from hullcap.errors import HullcapWarning
from hullcap.synth import synthesize
from hullcap.template import Template
from hullcap.track.apf import APFConfig
from hullcap.track.options import TrackOptions


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    """``hullcap ARGV``: (exit status, stdout, stderr); argparse's SystemExit gives its status."""
    capsys.readouterr()
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:
        rc = exc.code
    out = capsys.readouterr()
    return rc, out.out, out.err


def error_line(err: str, command: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith(f"hullcap {command}: error: ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def take(tmp_path_factory) -> Path:
    """A 2-frame synthetic take (ring8)."""
    root = tmp_path_factory.mktemp("cli")
    synthesize(demo_clip_path(), root / "take", frames=(0, 2), fps=30, rig="ring8", seed=0)
    return root / "take"


# ------------------------------------------------------------------------------------------ help
@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_command_has_help(capsys, command):
    rc, out, _ = run_cli(capsys, command, "--help")
    assert rc == 0 and out.startswith(f"usage: hullcap {command}")


def test_hullcap_help_lists_every_command_without_the_library(capsys):
    rc, out, _ = run_cli(capsys, "--help")
    assert rc == 0 and all(c in out for c in COMMANDS)
    code = ("import sys\nfrom hullcap.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('numba', 'scipy', 'hullcap.carve', 'hullcap.config') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip().splitlines()[-1] == "[]"


# --------------------------------------------------------------- without --config: as before
def _parsed(*argv):
    return build_parser(only=argv[0]).parse_args(list(argv))


def test_without_a_config_the_settings_are_the_old_defaults():
    """The command-line defaults and the config's defaults agree, so that a command given no file
    builds exactly what it built before."""
    a = _parsed("carve", "T", "--out", "O")
    # a take's carving applies the scene rules (floor, one subject, static scenery) by default
    old = CarveOptions(voxel_size=a.voxel_size, max_misses=a.max_misses, unseen=a.unseen, tolerance_px=a.tolerance_px,
                       **SCENE_DEFAULTS)
    assert carve_settings(None) == old
    assert carve_settings(None, voxel_size=0.02) == old.replace(voxel_size=0.02)
    a = _parsed("template", "T", "--out", "O")
    kw = template_settings(None)
    assert (kw["voxel_size"], kw["max_misses"], kw["seed"], kw["segmentation"]) == (
        a.voxel_size, a.max_misses, a.seed, a.segmentation)
    assert CarveOptions.resolve(None, kw["carve_options"], voxel_size=0.01, max_misses=0, tolerance_px=0.0) == \
        CarveOptions(voxel_size=0.01, max_misses=0, tolerance_px=0.0, **SCENE_DEFAULTS)
    # the template is carved as hullcap run carves it: the run's tolerance, misses from the masks
    assert (kw["tolerance_px"], kw["max_misses"], kw["subject_height"]) == (track_settings(None)["tolerance_px"], None, 0.0)
    a = _parsed("track", "T", "--out", "O")
    kw = track_settings(None)
    assert kw["config"] == APFConfig(n_particles=a.particles, n_layers=a.layers)
    assert kw["options"] == TrackOptions(icp=a.icp, recover=not a.no_recover, feedback=a.feedback,
                                         backward=not a.no_backward)
    assert (kw["method"], kw["seed"], kw["init_joints"], kw["voxel_size"]) == (a.method, a.seed, "auto", a.voxel_size)
    assert kw["tolerance_px"] == 1.0 and a.tolerance_px is None  # track_take's default for None
    assert not getattr(a, "given", ())


def test_the_default_config_round_trips(capsys, tmp_path):
    rc, text, _ = run_cli(capsys, "config", "--default")
    assert rc == 0 and "[carve]" in text and "[template]" in text
    p = write(tmp_path, "d.toml", text)
    assert load_config(p) == default_config()
    rc, again, _ = run_cli(capsys, "config", p)
    assert rc == 0 and again == text
    # the default file gives every command what it gets without one
    assert carve_settings(p) == carve_settings(None)
    assert template_settings(p) == template_settings(None)
    assert track_settings(p) == track_settings(None)
    assert run_settings(load_config(p)) == run_settings(default_config())


# ------------------------------------------------------------------------ the one precedence
def test_run_voxel_size_wins_over_carve_where_not_the_default(tmp_path):
    """[carve] holds voxel_size and tolerance_px; [run]'s (older files) win where not the default,
    for every command (hullcap run's run_settings, batch's hulls, carve, template, track)."""
    only_carve = load_config(write(tmp_path, "a.toml", "[carve]\nvoxel_size = 0.02\ntolerance_px = 2.0\n"))
    only_run = load_config(write(tmp_path, "b.toml", "[run]\nvoxel_size = 0.03\ntolerance_px = 3.0\n"))
    both = load_config(write(tmp_path, "c.toml", "[run]\nvoxel_size = 0.03\n[carve]\nvoxel_size = 0.02\n"))
    for cfg, voxel, tol in ((only_carve, 0.02, 2.0), (only_run, 0.03, 3.0), (both, 0.03, 1.0)):
        assert (carving(cfg)["voxel_size"], carving(cfg)["tolerance_px"]) == (voxel, tol)
        r = run_settings(cfg)
        assert (r["voxel_size"], r["tolerance_px"]) == (voxel, tol)
        assert carve_settings(cfg).voxel_size == voxel
        assert template_settings(cfg)["voxel_size"] == voxel
        assert (track_settings(cfg)["voxel_size"], track_settings(cfg)["tolerance_px"]) == (voxel, tol)
    assert "win over [carve]'s when not the default" in config_toml(default_config())


def test_a_run_warns_of_carve_and_template_values_it_does_not_use(tmp_path):
    cfg = load_config(write(tmp_path, "w.toml", '[template]\nsegmentation = "planes"\n[carve]\nunseen = "carve"\n'
                                                "voxel_size = 0.02\n"))
    with pytest.warns(HullcapWarning, match=r"hullcap run does not use \[carve\] unseen, \[template\] segmentation"):
        warn_unread(cfg, "run", "w.toml")
    assert template_settings(cfg)["segmentation"] == "planes"
    assert template_settings(cfg)["carve_options"]["unseen"] == "carve"
    assert carve_settings(cfg).unseen == "carve"


# ------------------------------------------------------------------------ bad values
@pytest.mark.parametrize("command", ["carve", "template", "track"])
@pytest.mark.parametrize("text, words", [
    ('[carve]\nunseen = "never"\n', ['[carve] unseen = "never"', 'one of "keep", "carve"']),
    ("[carve]\nvoxel_size = 1\n", ["[carve] voxel_size = 1", "0.001 <= voxel_size <= 0.2"]),
    ("[carve]\nz_range = [2.0, 1.0]\n", ["[carve] z_range = [2.0, 1.0]", "lo < hi"]),
    ("[carve]\nmax_misse = 1\n", ["unknown key(s) in [carve]: max_misse (did you mean max_misses?)"]),
    ('[template]\nsegmentation = "magic"\n', ['[template] segmentation = "magic"']),
])
def test_a_bad_config_value_is_one_error_naming_file_section_and_key(capsys, tmp_path, command, text, words):
    bad = write(tmp_path, "bad.toml", text)
    out = tmp_path / "out"
    rc, _, err = run_cli(capsys, command, tmp_path / "no-take", "--out", out, "--config", bad)
    assert rc == 2
    line = error_line(err, command)
    for w in [f"{bad}: ", *words]:
        assert w in line, line
    assert not out.exists()


# ------------------------------------------------------------------------ the commands with a file
def test_carve_reads_its_section_and_the_command_line_wins(capsys, take, tmp_path):
    cfg = write(tmp_path, "c.toml", "[carve]\nvoxel_size = 0.02\ntolerance_px = 2.0\n")
    rc, out, err = run_cli(capsys, "carve", take, "--out", tmp_path / "a", "--frames", "0:1", "--config", cfg)
    assert rc == 0, err
    hull = Hull.load_npz(tmp_path / "a" / "000000.npz")
    assert hull.grid.voxel_size == 0.02 and hull.info["tolerance_px"] == 2.0
    rc, out, err = run_cli(capsys, "carve", take, "--out", tmp_path / "b", "--frames", "0:1", "--config", cfg,
                           "--voxel-size", "0.015")
    assert rc == 0, err
    hull = Hull.load_npz(tmp_path / "b" / "000000.npz")
    assert hull.grid.voxel_size == 0.015 and hull.info["tolerance_px"] == 2.0


def test_template_reads_its_sections_and_the_command_line_wins(capsys, take, tmp_path):
    cfg = write(tmp_path, "t.toml", '[carve]\nvoxel_size = 0.02\n[template]\nsegmentation = "planes"\n')
    rc, _, err = run_cli(capsys, "template", take, "--out", tmp_path / "a", "--init-joints", "groundtruth",
                         "--config", cfg)
    assert rc == 0, err
    tpl = Template.load(tmp_path / "a")
    assert tpl.voxel_size == 0.02 and tpl.info["segmentation"]["method"] == "planes"
    rc, _, err = run_cli(capsys, "template", take, "--out", tmp_path / "b", "--init-joints", "groundtruth",
                         "--config", cfg, "--voxel-size", "0.015", "--segmentation", "bones")
    assert rc == 0, err
    tpl = Template.load(tmp_path / "b")
    assert tpl.voxel_size == 0.015 and tpl.info["segmentation"]["method"] == "bones"


def test_track_reads_its_sections_and_the_command_line_wins(capsys, take, tmp_path):
    cfg = write(tmp_path, "k.toml", "[carve]\nvoxel_size = 0.02\n[search]\nn_particles = 20\nn_layers = 2\n"
                                    "fit_iterations = 5\n[tracking]\nrelabel_layers = 2\n")
    common = ["track", take, "--frames", "0:2", "--init-joints", "truth", "--no-progress", "--config", cfg]
    rc, _, err = run_cli(capsys, *common, "--out", tmp_path / "a")
    assert rc == 0, err
    run = json.loads((tmp_path / "a" / "run.json").read_text())["params"]
    assert run["voxel_size"] == 0.02 and run["apf"]["n_particles"] == 20 and run["apf"]["n_layers"] == 2
    assert run["apf"]["fit_iterations"] == 5 and run["options"]["relabel_layers"] == 2
    rc, _, err = run_cli(capsys, *common, "--out", tmp_path / "b", "--particles", "30", "--voxel-size", "0.015")
    assert rc == 0, err
    run = json.loads((tmp_path / "b" / "run.json").read_text())["params"]
    assert run["voxel_size"] == 0.015 and run["apf"]["n_particles"] == 30 and run["apf"]["n_layers"] == 2
