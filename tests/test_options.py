"""The options tree ([run], [search], [tracking], [surface]) and the commands' numbers.

Every wrong value is one ``hullcap CMD: error: ...`` line (exit 2) naming the file, the [section]
and the key, the value found and what is expected, every violation of a file in that one line;
it comes before any work (``hullcap run --config`` writes nothing, a wrong [surface] value is no
longer found after tracking). Command-line numbers fail at parse time naming the option and the
accepted range. Valid configs and options read exactly as before.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import fields
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from hullcap import rules
from hullcap.cli import build_parser, main
from hullcap.config import (
    RANGES,
    RUN_OWNED,
    SECTIONS,
    config_toml,
    config_tree,
    default_config,
    load_config,
    option_type,
    run_settings,
    schema,
)
from hullcap.demo import demo_clip_path
from hullcap.errors import HullcapError
from hullcap.surface.stage import SurfaceOptions
from hullcap.synth import synthesize
from hullcap.track.apf import APFConfig
from hullcap.track.options import TrackOptions

from cli_helpers import assert_error, digest, run_cli

PROPS = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                        HealthCheck.function_scoped_fixture])


# ------------------------------------------------------------------------------------------ helpers
def config_fails(capsys, tmp_path, text: str, *parts) -> str:
    """``hullcap config FILE`` on a file of ``text`` fails naming the file and ``parts``."""
    p = tmp_path / "cfg.toml"
    p.write_text(text)
    rc, err = run_cli(capsys, "config", p)
    return assert_error(rc, err, "config", f"{p}: ", *parts)


@pytest.fixture(scope="module")
def take(tmp_path_factory) -> Path:
    """A valid 2-frame synthetic take (ring8)."""
    root = tmp_path_factory.mktemp("options")
    synthesize(demo_clip_path(), root / "take", frames=(0, 2), fps=30, rig="ring8", seed=0)
    return root / "take"


# ------------------------------------------------------------------------------ the schema itself
def test_every_dataclass_field_has_a_rule_and_every_range_a_field():
    sch = schema()
    for name, cls in SECTIONS.items():
        assert set(sch[name]) == {f.name for f in fields(cls)} - set(RUN_OWNED)
    assert set(sch["run"]) == set(default_config()["run"])
    for sec, ranges in RANGES.items():
        assert set(ranges) <= set(sch[sec]), sec
    # the defaults themselves pass, unchanged
    assert config_tree(default_config()) == default_config()


# --------------------------------------------------------------------- bad values, one per case
#: (section, key, TOML value, words of the message besides "[section] key = value")
BAD = [
    ("run", "seed", '"abc"', "expected an integer 0 <= seed < 2**32"),
    ("run", "seed", "-1", "expected an integer 0 <= seed < 2**32"),
    ("run", "seed", "4294967296", "2**32"),
    ("run", "seed", "1.5", "an integer"),
    ("run", "seed", "true", "an integer"),
    ("run", "voxel_size", '"1cm"', "0.01 for 1cm"),
    ("run", "voxel_size", "1", "0.01 for 1 cm or 0.001 for 1 mm"),
    ("run", "voxel_size", "10", "0.1 for 10 cm or 0.01 for 10 mm"),
    ("run", "voxel_size", "0", "0.001 <= voxel_size <= 0.2"),
    ("run", "voxel_size", "-0.01", "metres"),
    ("run", "voxel_size", "nan", "voxel_size"),
    ("run", "voxel_size", "inf", "voxel_size"),
    ("run", "tolerance_px", "-2", "0 <= tolerance_px <= 100"),
    ("run", "tolerance_px", "nan", "pixels"),
    ("run", "method", '"lm"', 'one of "apf", "apf-lm"'),
    ("run", "init_joints", '"nowhere.json"', "nowhere.json is not a file"),
    ("run", "init_joints", "3", '"auto", "truth"'),
    ("run", "surface", '"false"', "true or false"),
    ("run", "report", "1", "true or false"),
    ("run", "exports", "[]", "true or false"),
    ("search", "n_particles", '"100"', "2 <= n_particles <= 100000"),
    ("search", "n_particles", "0", "2 <= n_particles"),
    ("search", "n_particles", "100.5", "an integer"),
    ("search", "n_particles", "true", "an integer"),
    ("search", "n_particles", "1e9", "n_particles <= 100000"),
    ("search", "n_layers", "0", "1 <= n_layers"),
    ("search", "n_layers", "99999999999999999999999", "n_layers <= 1000"),
    ("search", "survival", "1", "0 < survival < 1"),
    ("search", "survival", "0", "0 < survival < 1"),
    ("search", "std_joint", "-0.1", "0 <= std_joint <= 2*pi"),
    ("search", "std_translation", "inf", "metres"),
    ("search", "std_scale", "[1.0, 2.0]", "a list of 42"),
    ("search", "std_scale", "[" + ", ".join(["-1.0"] + ["1.0"] * 41) + "]", "each 0 <= x <= 100"),
    ("search", "shrink", "0", "0 < shrink <= 1"),
    ("search", "n_combinations", "3", "0 <= n_combinations <= 2"),
    ("search", "output", '"median"', '"best", "mean", "better"'),
    ("search", "collision_threshold", "-1", ">= 0 (inf: off)"),
    ("search", "collision_threshold", "nan", ">= 0"),
    ("search", "keep_prediction", '"yes"', "true or false"),
    ("search", "fit_iterations", "0", "1 <= fit_iterations"),
    ("tracking", "label_pose", '"next"', '"best", "prediction", "previous"'),
    ("tracking", "label_damping", "2", "0 <= label_damping <= 1"),
    ("tracking", "icp", '"fast"', '"segments", "articulated", "none"'),
    ("tracking", "icp_rounds", "0", "1 <= icp_rounds"),
    ("tracking", "relabel_layers", "0", "1 <= relabel_layers"),
    ("tracking", "relabel_std", "0", "0 < relabel_std"),
    ("tracking", "rescue_jump", "0.5", "0 (off) or a number 1 < rescue_jump"),
    ("tracking", "rescue_window", "2", "3 <= rescue_window"),
    ("tracking", "backward_below", "0", "0 < backward_below <= 1"),
    ("tracking", "backward_lead", "-1", "0 <= backward_lead"),
    ("tracking", "sample_rate", "0", "0 < sample_rate <= 1"),
    ("tracking", "collision_rate", "1.5", "0 < collision_rate <= 1"),
    ("tracking", "recover_outside", "-0.1", "0 <= recover_outside <= 1"),
    ("tracking", "checkpoint_every", "0", "1 <= checkpoint_every"),
    ("tracking", "feedback", '"false"', "true or false"),
    ("surface", "alpha", "0", "0 < alpha"),
    ("surface", "alpha", "-1", "0 < alpha"),
    ("surface", "iterations", "-1", "0 <= iterations <= 1000"),
    ("surface", "iterations", "2.5", "an integer"),
    ("surface", "refine", '"false"', "true or false"),
    ("surface", "ply", "0", "true or false"),
]


@pytest.mark.parametrize("sec, key, value, words", BAD, ids=[f"{s}.{k}={v[:12]}" for s, k, v, _ in BAD])
def test_bad_value_through_hullcap_config(capsys, tmp_path, sec, key, value, words):
    line = config_fails(capsys, tmp_path, f"[{sec}]\n{key} = {value}\n", f"[{sec}] {key} = ", "expected", words)
    assert ";" not in line  # one violation, one item


def _wrong_values(rule: rules.Rule) -> list[str]:
    """TOML texts that ``rule`` must reject: a wrong type, and each side of its range."""
    other = {"bool": ['"true"', "1", "0.0", "[true]"], "choice": ["1", "true", '"?"', '["best"]'],
             "joints": ["1", "false", '"no/such/joints.json"'], "floats": ['"1"', "[]", '["a"]', "1.0"]}
    if rule.kind in other:
        return other[rule.kind]
    out = ['"1"', "true", "[1]", "{a = 1}", "1979-05-27"]
    if rule.kind == "int":
        out += ["0.5", "nan"]
    else:
        out += ["nan", "-inf"] + ([] if rule.inf else ["inf"])
    if rule.lo is not None:
        out.append(repr(rule.lo) if rule.lo_open else repr(rule.lo - (1 if rule.kind == "int" else 1e-9)))
    if rule.hi is not None:
        out.append(repr(rule.hi) if rule.hi_open else repr(rule.hi + (1 if rule.kind == "int" else 1e-6)))
    return out


WRONG = [(sec, key, v) for sec, keys in schema().items() for key, rule in keys.items() for v in _wrong_values(rule)]


@pytest.mark.parametrize("sec, key, value", WRONG, ids=[f"{s}.{k}={v[:12]}" for s, k, v in WRONG])
def test_every_key_rejects_wrong_types_and_ranges(capsys, tmp_path, sec, key, value):
    rule = schema()[sec][key]
    config_fails(capsys, tmp_path, f"[{sec}]\n{key} = {value}\n", f"[{sec}] {key} = ", rule.expected(key))


def test_every_violation_of_a_file_in_one_line(capsys, tmp_path):
    line = config_fails(capsys, tmp_path,
                        '[run]\nseed = "abc"\nsurface = "false"\n[search]\nparticles = 3\nn_layers = 0\n'
                        "[tracking]\nicp_rounds = 1.5\n[surface]\nalpha = nan\n[junk]\nx = 1\n",
                        '[run] seed = "abc"', '[run] surface = "false"', "unknown key(s) in [search]: particles "
                        "(did you mean n_particles?)", "[search] n_layers = 0", "[tracking] icp_rounds = 1.5",
                        "[surface] alpha = nan", "unknown section [junk]")
    assert line.count("; ") == 6


def test_sections_keys_and_files_that_are_wrong(capsys, tmp_path):
    config_fails(capsys, tmp_path, "run = 3\n", "run = 3: expected a [run] table")
    config_fails(capsys, tmp_path, "[search]\nseed = 1\n", "unknown key(s) in [search]: seed")
    config_fails(capsys, tmp_path, "[serach]\nn_layers = 2\n", "unknown section [serach] (did you mean search?)")
    config_fails(capsys, tmp_path, "[run\n", "not valid TOML")
    config_fails(capsys, tmp_path, "[search]\nn_layers = " + "9" * 5000 + "\n", "not valid TOML")
    p = tmp_path / "cfg.toml"
    p.write_bytes(b"[run]\nseed = 1 # \xff\xfe\n")
    assert_error(*run_cli(capsys, "config", p), "config", "not a UTF-8 text file")
    assert_error(*run_cli(capsys, "config", tmp_path), "config", f"{tmp_path}: cannot read the config file")
    assert_error(*run_cli(capsys, "config", tmp_path / "none.toml"), "config", "config file is missing")


def test_particles_too_few_for_the_combinations(capsys, tmp_path):
    """The one check across keys: 2 diffused particles beside apf-lm's combination particles."""
    config_fails(capsys, tmp_path, "[search]\nn_particles = 3\n", "[search] n_particles = 3: expected at least 4")
    cfg = load_config_text(tmp_path, '[run]\nmethod = "apf"\n[search]\nn_particles = 3\n')
    APFConfig(**cfg["search"], method="apf").validate()
    with pytest.raises(HullcapError, match=r"run_take: \[search\] n_particles = 3: expected at least 4"):
        run_settings(cfg, "run_take", method="apf-lm")


def load_config_text(tmp_path: Path, text: str) -> dict:
    p = tmp_path / "ok.toml"
    p.write_text(text)
    return load_config(p)


# ------------------------------------------------------------------------------ valid configs read as before
def test_default_config_written_back_reads_unchanged(capsys, tmp_path):
    assert main(["config", "--default"]) == 0
    text = capsys.readouterr().out
    (tmp_path / "d.toml").write_text(text)
    assert load_config(tmp_path / "d.toml") == default_config()
    assert main(["config", str(tmp_path / "d.toml")]) == 0
    assert capsys.readouterr().out == text


def test_values_pass_as_given(tmp_path):
    """An int for a float key stays that int (the code got it so before); an integral float for an
    integer key is that integer; the tests' small configs read back equal."""
    cfg = load_config_text(tmp_path, "[search]\nstd_joint = 0\nn_particles = 40.0\nshrink = 1\n"
                                     "collision_threshold = inf\nstd_scale = [" + ", ".join(["1"] * 42) + "]\n"
                                     "[tracking]\nrescue_jump = 0\n[run]\ntolerance_px = 3\n")
    s = cfg["search"]
    assert type(s["std_joint"]) is int and s["std_joint"] == 0
    assert type(s["n_particles"]) is int and s["n_particles"] == 40
    assert s["shrink"] == 1 and s["collision_threshold"] == math.inf and s["std_scale"] == [1.0] * 42
    assert cfg["tracking"]["rescue_jump"] == 0 and type(cfg["run"]["tolerance_px"]) is int
    APFConfig(**s).validate()
    small = default_config()
    small["run"].update(init_joints="truth", voxel_size=0.02, surface=False)
    small["search"].update(n_layers=2, n_particles=20, fit_iterations=10)
    small["tracking"].update(checkpoint_every=1, relabel_layers=2, icp_rounds=1, relabel=False)
    small["surface"].update(iterations=2)
    (tmp_path / "small.toml").write_text(config_toml(small))
    assert load_config(tmp_path / "small.toml") == small


# ------------------------------------------------------------------------- hullcap run: before any work
def test_run_with_a_bad_config_writes_nothing(capsys, take, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[run]\nvoxel_size = 0.02\ninit_joints = "truth"\n[surface]\nrefine = "false"\n')
    before = digest(take)
    out = tmp_path / "run"
    rc, err = run_cli(capsys, "run", take, "--out", out, "--config", bad, "--no-progress")
    assert_error(rc, err, "run", f"{bad}: ", '[surface] refine = "false"', "true or false")
    assert not out.exists()
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    kept = digest(out)
    rc, err = run_cli(capsys, "run", take, "--out", out, "--config", bad, "--no-progress")
    assert_error(rc, err, "run", '[surface] refine = "false"')
    assert digest(out) == kept and digest(take) == before


def test_run_take_checks_library_dicts_and_arguments_first(take, tmp_path):
    """A dict from a library caller, and the seed/method/init_joints arguments, are checked before
    the take is tracked: a wrong [surface] value no longer waits for the end of tracking."""
    from hullcap.pipeline import run_take
    from hullcap.track.run import track_take

    out = tmp_path / "run"
    cases = [({"config": {"surface": {"iterations": -1}}}, r"config: \[surface\] iterations = -1"),
             ({"config": {"tracking": {"recover": "no"}}}, r'config: \[tracking\] recover = "no"'),
             ({"config": {"search": {"n_particles": 3.5}, "surface": {"alpha": 0}}},
              r"n_particles = 3.5: .*; \[surface\] alpha = 0"),
             ({"config": {"run": {"seed": 2**40}}}, r"\[run\] seed = 1099511627776"),
             ({"config": {"run": []}}, r"run = \[\]: expected a \[run\] table"),
             ({"config": [1]}, r"config: expected a table of sections"),
             ({"seed": -1}, r"run_take: seed = -1: expected an integer 0 <= seed < 2\*\*32"),
             ({"seed": "7"}, r'run_take: seed = "7"'),
             ({"method": "lm"}, r'run_take: method = "lm"'),
             ({"init_joints": str(tmp_path / "none.json")}, r"none.json is not a file")]
    for kw, match in cases:
        with pytest.raises(HullcapError, match=match):
            run_take(take, out, progress=False, **kw)
        assert not out.exists()
    for kw, match in [({"seed": -1}, r"track: seed = -1"), ({"voxel_size": 2.0}, r"track: voxel_size = 2.0"),
                      ({"tolerance_px": float("nan")}, r"track: tolerance_px = nan"),
                      ({"config": APFConfig(n_particles=3)}, r"APF: n_particles 3"),
                      ({"options": TrackOptions(icp_rounds=0)}, r"icp_rounds must be")]:
        with pytest.raises(HullcapError, match=match):
            track_take(take, out, progress=False, **kw)
        assert not out.exists()


# ------------------------------------------------------------------------------- hullcap batch
@pytest.mark.parametrize("option, value, words", [
    ("--timeout", "-5", "a finite number > 0"), ("--timeout", "0", "> 0"), ("--timeout", "nan", "> 0"),
    ("--workers", "0", "an integer >= 1"), ("--workers", "-2", ">= 1"), ("--chunk", "0", ">= 1"),
    ("--retries", "-1", "an integer >= 0"), ("--numba-threads", "0", ">= 1"), ("--seed", "-1", "2**32"),
    ("--workers", "1.5", "an integer")])
def test_batch_numbers(capsys, monkeypatch, take, tmp_path, option, value, words):
    from hullcap import batch

    monkeypatch.setattr(batch, "_connect", lambda *a, **k: pytest.fail("a cluster was started"))
    out = tmp_path / "batch"
    rc, err = run_cli(capsys, "batch", take, "--out", out, option, value, "--no-progress")
    assert_error(rc, err, "batch", f"argument {option}: expected", words, repr(value))
    assert not out.exists()


def test_run_batch_checks_before_any_cluster(monkeypatch, take, tmp_path):
    from hullcap import batch

    monkeypatch.setattr(batch, "_connect", lambda *a, **k: pytest.fail("a cluster was started"))
    out = tmp_path / "batch"
    for kw, match in [({"workers": 0}, r"batch: --workers = 0: expected an integer >= 1"),
                      ({"numba_threads": -1}, r"--numba-threads = -1"), ({"timeout": -5}, r"--timeout = -5"),
                      ({"chunk": 0}, r"--chunk = 0"), ({"retries": -1}, r"--retries = -1"),
                      ({"chunk": 2.5}, r"--chunk = 2.5"),
                      ({"config": {"surface": {"alpha": -1}}}, r"config: \[surface\] alpha = -1"),
                      ({"seed": -3}, r"run_batch: seed = -3")]:
        with pytest.raises(HullcapError, match=match):
            batch.run_batch([take], out, progress=False, **kw)
        assert not out.exists()
    with pytest.raises(HullcapError, match=r"--workers = 0"):
        batch.local_cluster(0)


def test_batch_config_file_is_checked(capsys, take, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[search]\nn_layers = -1\n")
    out = tmp_path / "batch"
    assert_error(*run_cli(capsys, "batch", take, "--out", out, "--config", bad), "batch", "[search] n_layers = -1")
    assert not out.exists()


# --------------------------------------------------------------------------- command-line numbers
CLI_BAD = [
    (["carve", "T", "--out", "O"], "--voxel-size", ["0", "-1", "nan", "inf", "1cm", "0.5"]),
    (["track", "T", "--out", "O"], "--voxel-size", ["0", "-1", "nan"]),
    (["template", "T", "--out", "O"], "--voxel-size", ["0", "-1", "nan"]),
    (["track", "T", "--out", "O"], "--particles", ["0", "-5", "1.5", "x"]),
    (["track", "T", "--out", "O"], "--layers", ["-3", "0"]),
    (["track", "T", "--out", "O"], "--seed", ["-1", "4294967296", "abc"]),
    (["track", "T", "--out", "O"], "--tolerance-px", ["-2", "nan", "inf"]),
    (["carve", "T", "--out", "O"], "--tolerance-px", ["-2"]),
    (["carve", "T", "--out", "O"], "--max-misses", ["-1", "0.5"]),
    (["template", "T", "--out", "O"], "--max-misses", ["-1"]),
    (["template", "T", "--out", "O"], "--seed", ["-1"]),
    (["template", "T", "--out", "O"], "--frame", ["-1"]),
    (["synth", "--motion", "m.bvh", "--out", "O"], "--fps", ["0", "-30", "nan", "inf"]),
    (["synth", "--motion", "m.bvh", "--out", "O"], "--seed", ["-1"]),
    (["import", "S", "--out", "O"], "--fps", ["0"]),
    (["import", "S", "--out", "O"], "--background-frames", ["0", "-1"]),
    (["import", "S", "--out", "O"], "--fill-holes", ["-1"]),
    (["import", "S", "--out", "O"], "--threshold", ["-1", "nan"]),
    (["import", "S", "--out", "O"], "--shadow-distance", ["-1"]),
    (["demo"], "--seed", ["-1"]),
    (["run", "T", "--out", "O"], "--seed", ["-1", "x"]),
    (["report", "R"], "--frames", ["-1"]),
    (["export", "R"], "--max-morph-values", ["0"]),
    (["view", "O"], "--port", ["0", "70000"]),
]
CLI_CASES = [(argv, opt, v) for argv, opt, vals in CLI_BAD for v in vals]


@pytest.mark.parametrize("argv, option, value", CLI_CASES, ids=[f"{a[0]}{o}={v}" for a, o, v in CLI_CASES])
def test_bad_command_line_number(capsys, tmp_path, argv, option, value):
    rc, err = run_cli(capsys, *argv, f"{option}={value}")
    assert_error(rc, err, argv[0], f"argument {option}: expected", repr(value))


def _parse(*argv):
    return build_parser(only=argv[0]).parse_args(list(argv))


def test_command_line_numbers_parse_as_before():
    """Defaults unchanged; valid values reach the code as int() / float() gave them."""
    a = _parse("track", "T", "--out", "O")
    assert (a.seed, a.particles, a.layers, a.voxel_size, a.tolerance_px) == (0, 100, 10, 0.01, None)
    a = _parse("track", "T", "--out", "O", "--seed", "7", "--particles", "40", "--layers", "3", "--voxel-size",
               "0.02", "--tolerance-px", "2.5")
    assert (a.seed, a.particles, a.layers, a.voxel_size, a.tolerance_px) == (7, 40, 3, 0.02, 2.5)
    assert type(a.particles) is int and type(a.voxel_size) is float
    a = _parse("carve", "T", "--out", "O", "--max-misses", "1", "--tolerance-px", "0")
    assert (a.voxel_size, a.max_misses, a.tolerance_px) == (0.01, 1, 0.0)
    a = _parse("batch", "T", "--out", "O", "--timeout", "120", "--workers", "2", "--retries", "0")
    assert (a.timeout, a.workers, a.retries, a.chunk, a.numba_threads) == (120.0, 2, 0, 8, None)
    assert type(a.timeout) is float
    a = _parse("synth", "--motion", "m", "--out", "O", "--fps", "25")
    assert (a.fps, a.seed) == (25.0, 0)
    a = _parse("import", "S", "--out", "O", "--threshold", "0", "--shadow-distance", "0")
    assert (a.threshold, a.shadow_distance, a.fill_holes, a.background_frames, a.fps) == (0.0, 0.0, 0, 31, None)
    a = _parse("report", "R", "--frames", "0")
    assert a.frames == 0
    assert _parse("view", "O").port == 8080 and _parse("export", "R").max_morph_values is None


# ------------------------------------------------------------------------------------- properties
_SCH = schema()
_KEYS = sorted({k for keys in _SCH.values() for k in keys}) + ["method", "seed", "n_particle", "", "é", "a.b"]
_SECTIONS = list(_SCH) + ["junk", "RUN", ""]


def _near(rule: rules.Rule, default) -> list:
    """Values at and around ``rule``'s edges (valid and not), and the default."""
    if rule.kind == "bool":
        return [True, False, "true", 0, 1]
    if rule.kind == "choice":
        return list(rule.choices) + ["x", "", 1]
    if rule.kind == "joints":
        return ["auto", "truth", "groundtruth", "no/such.json", "\x00", "a" * 5000]
    if rule.kind == "floats":
        return [[1.0] * 42, [0] * 42, [1.0] * 41, [-1.0] + [1.0] * 41, [math.nan] * 42, [], "x"]
    out = [default] if default is not None else []
    for b in (rule.lo, rule.hi):
        if b is not None:
            out += [b, b + 1, b - 1] if rule.kind == "int" else [b, math.nextafter(b, math.inf),
                                                                    math.nextafter(b, -math.inf)]
    if rule.lo is not None and rule.hi is not None:
        mid = (rule.lo + rule.hi) / 2
        out += [int(mid), float(int(mid))] if rule.kind == "int" else [mid]
    if rule.off is not None:
        out.append(rule.off)
    return out + [math.inf, math.nan, -0.0]


def _default(sec, key):
    return default_config().get(sec, {}).get(key)


_NEAR = {(s, k): _near(r, _default(s, k)) for s, keys in _SCH.items() for k, r in keys.items()}

_scalars = st.one_of(st.booleans(), st.integers(), st.integers(min_value=-2**80, max_value=2**80),
                     st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
                     st.sampled_from(["auto", "truth", "apf", "best", "1cm", "nan"]))
_anything = st.recursive(_scalars, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c,
                                                                                       max_size=3), max_leaves=8)


def _accepts(rule, v) -> bool:
    try:
        rule.coerce(v)
    except rules.Invalid:
        return False
    return True


#: the edge values each key's rule accepts: trees of them test the checks across keys and the
#: dataclasses' own validate()
_VALID = {sk: [v for v in near if _accepts(_SCH[sk[0]][sk[1]], v)] for sk, near in _NEAR.items()}


@st.composite
def _value(draw, sec, key, clean=False):
    if clean and _VALID.get((sec, key)):
        return draw(st.sampled_from(_VALID[(sec, key)]))
    near = _NEAR.get((sec, key))
    if near and draw(st.integers(0, 3)):
        return draw(st.sampled_from(near))
    return draw(_anything)


@st.composite
def trees(draw):
    """Random option trees: half of them real sections and keys with values their rules accept
    (the checks across keys decide), the others values at the rules' edges or anything, and junk."""
    if draw(st.booleans()):
        return {sec: {k: draw(_value(sec, k, clean=True))
                      for k in draw(st.lists(st.sampled_from(list(_SCH[sec])), max_size=8, unique=True))}
                for sec in draw(st.lists(st.sampled_from(list(_SCH)), max_size=4, unique=True))}
    tree = {}
    for sec in draw(st.lists(st.sampled_from(_SECTIONS), max_size=5, unique=True)):
        if not draw(st.integers(0, 7)):
            tree[sec] = draw(_anything)
            continue
        real = list(_SCH.get(sec, {}))
        keys = draw(st.lists(st.sampled_from(real) if real and draw(st.integers(0, 5)) else st.sampled_from(_KEYS),
                             max_size=6, unique=True))
        tree[sec] = {k: draw(_value(sec, k)) for k in keys}
    return tree


def _check_accepted(cfg: dict) -> None:
    """What the code builds from an accepted tree builds without error."""
    r = cfg["run"]
    APFConfig(**cfg["search"], method=r["method"], seed=r["seed"]).validate()
    TrackOptions(**cfg["tracking"]).validate()
    SurfaceOptions(**cfg["surface"])
    assert cfg["surface"]["alpha"] > 0 and cfg["surface"]["iterations"] >= 0  # SilhouetteDeformer's own checks
    assert set(cfg) == set(_SCH) and all(set(cfg[s]) <= set(_SCH[s]) for s in cfg)


@PROPS
@given(trees())
def test_any_tree_gives_an_accepted_config_or_one_hullcap_error(tree):
    try:
        cfg = config_tree(tree, "t.toml")
    except HullcapError as exc:
        msg = str(exc)
        assert msg.startswith("t.toml: ") and "\n" not in msg
        return
    _check_accepted(cfg)
    for sec, vals in tree.items():
        for k, v in vals.items():
            assert cfg[sec][k] == v or (isinstance(v, list) and cfg[sec][k] == [float(x) for x in v])


@PROPS
@given(st.sampled_from(sorted(_NEAR)).flatmap(lambda sk: st.tuples(st.just(sk), _value(*sk))))
def test_one_value_is_accepted_or_named(case):
    (sec, key), v = case
    try:
        cfg = config_tree({sec: {key: v}}, "c.toml")
    except HullcapError as exc:
        named = f"[{sec}] {key} = " in str(exc) or "[search] n_particles = " in str(exc)  # the check across keys
        assert named, str(exc)
        return
    _check_accepted(cfg)


@settings(PROPS, max_examples=60)
@given(trees())
def test_any_toml_file_gives_an_accepted_config_or_one_hullcap_error(tmp_path_factory, tree):
    try:
        text = tomli_w.dumps(tree)
    except (TypeError, ValueError):  # what TOML cannot write (none of it reaches a user's file)
        assume(False)
    p = tmp_path_factory.mktemp("prop") / "t.toml"
    p.write_text(text)
    try:
        cfg = load_config(p)
    except HullcapError as exc:
        assert str(exc).startswith(f"{p}: ")
        return
    _check_accepted(cfg)
    p.write_text(config_toml(cfg))
    assert load_config(p) == cfg


_HELPERS = {"positive_int": (rules.positive_int, rules.POSITIVE_INT), "nonneg_int": (rules.nonneg_int, rules.NONNEG_INT),
            "positive_float": (rules.positive_float, rules.POSITIVE_FLOAT),
            "nonneg_float": (rules.nonneg_float, rules.NONNEG_FLOAT), "seed": (rules.seed, rules.SEED),
            "voxel_size": (rules.voxel_size, rules.VOXEL_SIZE), "tolerance_px": (rules.tolerance_px, rules.TOLERANCE_PX),
            "particles": (option_type("search", "n_particles"), schema()["search"]["n_particles"])}


@PROPS
@given(st.sampled_from(sorted(_HELPERS)),
       st.one_of(st.text(max_size=12), st.integers().map(str), st.floats().map(repr),
                 st.sampled_from(["nan", "-inf", "1e999", "1e2", "0x10", "1_000", " 3 ", "1cm", "-0"])))
def test_argparse_types_give_a_value_in_range_or_an_argparse_error(name, text):
    helper, rule = _HELPERS[name]
    try:
        v = helper(text)
    except argparse.ArgumentTypeError as exc:
        assert str(exc).startswith("expected ") and repr(text) in str(exc)
        return
    assert rule.coerce(v) == v and not (isinstance(v, float) and not math.isfinite(v))
