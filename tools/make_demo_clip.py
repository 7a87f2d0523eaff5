"""Cut the demo clip shipped in the package from a CMU clip (default: 07_01 walk).

    python tools/make_demo_clip.py ../shared/data/motion/cmu/07_01.bvh

Writes src/hullcap/data/demo_walk.bvh: clip frames 1..240 (2 s at 120 fps, skipping the T-pose
frame 0), resampled to 30 fps, so the demo take has 60 frames.
"""

import sys
from pathlib import Path

from hullcap.bvh import read_bvh, resample, select_frames, write_bvh

src = Path(sys.argv[1] if len(sys.argv) > 1 else "../shared/data/motion/cmu/07_01.bvh")
out = Path(__file__).resolve().parents[1] / "src/hullcap/data/demo_walk.bvh"
m = resample(select_frames(read_bvh(src), 1, 241), 30.0)
write_bvh(out, m)
print(f"wrote {out}: {m.values.shape[0]} frames at {1 / m.frame_time:.1f} fps")
