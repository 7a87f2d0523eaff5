"""tools/compare_runs.py, the refactoring check: equal runs pass, any changed array is named."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

_SPEC = importlib.util.spec_from_file_location("compare_runs", Path(__file__).parents[1] / "tools" / "compare_runs.py")
compare_runs = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(compare_runs)


def test_equal_runs_pass_and_a_changed_value_is_named(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        (d / "surfaces").mkdir(parents=True)
        np.savez(d / "poses.npz", chi=np.array([[0.1, np.nan]]), seconds=np.random.rand(3))
        np.savez(d / "surfaces" / "surfaces.npz", vertices=np.zeros((2, 3)))
        (d / "motion.bvh").write_text("HIERARCHY\n")
    assert compare_runs.compare(a, b) == []  # NaN equals NaN, timings skipped
    np.savez(b / "surfaces" / "surfaces.npz", vertices=np.full((2, 3), 1e-12))
    (b / "motion.bvh").write_text("HIERARCHY \n")
    assert compare_runs.compare(a, b) == ["differs: surfaces/surfaces.npz [vertices]", "differs: motion.bvh"]
    assert compare_runs.main([str(a), str(b)]) == 1
