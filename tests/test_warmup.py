"""hullcap.warmup's kernel list: one signature per kernel, exactly the ones a run calls them with.

A call site that passes another dtype, layout or writeability makes numba compile that kernel a
second time on a first run, and a list that no longer matches makes the background compile
useless; both fail here.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from numba.core.registry import CPUDispatcher

from hullcap import warmup

SRC = Path(warmup.__file__).resolve().parents[1]
# kernels called with two dtypes by design: volume.row_bounds on int voxel indices and float points
TWO_DTYPES = {("hullcap.volume", "row_bounds")}

# A fresh interpreter (so no other test's calls count): a 2-frame demo-clip take through every
# stage, then each listed kernel's signatures as manifest tokens.
_PROBE = """
import json, sys
from hullcap import warmup
from hullcap.demo import demo_clip_path
from hullcap.pipeline import run_take
from hullcap.synth import synthesize
out = sys.argv[1]
take = synthesize(demo_clip_path(), out + "/take", frames=(0, 2), fps=30, rig="ring8", progress=False).out
run_take(take, out + "/run", init_joints="truth", progress=False)
sigs = {}
for module, qualname, _ in warmup.read_manifest():
    d = warmup.dispatcher(module, qualname)
    sigs[module + " " + qualname] = [[warmup.format_type(t) for t in s] for s in d.signatures]
print(json.dumps(sigs))
"""


def _manifest_lines():
    text = (SRC / "hullcap" / "data" / warmup.MANIFEST).read_text()
    return [ln.split() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]


def test_manifest_lists_each_kernel_once_and_its_tokens_round_trip():
    lines = _manifest_lines()
    assert len(lines) >= 30  # the demo calls some 40 kernels from Python
    keys = [(m, q) for m, q, *_ in lines]
    twice = {k for k in keys if keys.count(k) > 1}
    assert twice <= TWO_DTYPES, f"kernels listed with two signatures: {sorted(twice - TWO_DTYPES)}"
    assert len({tuple(ln) for ln in lines}) == len(lines)
    for module, qualname, *tokens in lines:
        assert isinstance(warmup.dispatcher(module, qualname), CPUDispatcher), (module, qualname)
        assert [warmup.format_type(warmup.parse_type(t)) for t in tokens] == tokens


def test_bad_tokens_are_refused():
    for tok in ("float64:2", "float64:2:C:rw", "float64:2:C:ro:x"):
        try:
            warmup.parse_type(tok)
        except ValueError:
            continue
        raise AssertionError(tok)


def test_a_run_calls_each_listed_kernel_with_its_one_signature(tmp_path):
    env = {**os.environ, "HULLCAP_WARMUP": "0", "PYTHONPATH": str(SRC)}
    res = subprocess.run([sys.executable, "-c", _PROBE, str(tmp_path)], env=env, capture_output=True,
                         text=True, check=True)
    called = json.loads(res.stdout.strip().splitlines()[-1])
    listed = {}
    for module, qualname, *tokens in _manifest_lines():
        listed.setdefault(f"{module} {qualname}", []).append(tokens)
    for key, sigs in called.items():
        extra = [s for s in sigs if s not in listed[key]]
        assert not extra, f"{key} compiled for {extra} besides its listed {listed[key]}"
    # a 2-frame run reaches nearly all of them (a few serve only later frames' branches)
    assert sum(1 for s in called.values() if s) >= 0.8 * len(called)
