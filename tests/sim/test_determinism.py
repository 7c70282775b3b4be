"""Acceptance: a seed reproduces identical images, in this process and in a fresh one."""

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np

from sim.rig import StereoRig
from sim.stereo import synthesize

ROOT = Path(__file__).resolve().parents[2]
DIGEST = """
import hashlib, sys
from sim.rig import StereoRig
from sim.stereo import synthesize
s = synthesize(StereoRig.zed2i(width=640, height=360), int(sys.argv[1]))
h = hashlib.sha256()
for a in (s.left, s.right, s.render.left.depth_m, s.render.right.depth_m, s.render.left.owner):
    h.update(a.tobytes())
print(h.hexdigest())
"""


def _digest(sample) -> str:
    h = hashlib.sha256()
    for a in (sample.left, sample.right, sample.render.left.depth_m, sample.render.right.depth_m,
              sample.render.left.owner):
        h.update(a.tobytes())
    return h.hexdigest()


def test_same_seed_same_bytes_different_seed_different_scene():
    rig = StereoRig.zed2i(width=640, height=360)
    a, b, c = synthesize(rig, 21), synthesize(rig, 21), synthesize(rig, 22)
    assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
    assert _digest(a) == _digest(b)
    assert not np.array_equal(a.left, c.left)
    assert [t.as_dict() for t in a.truth] == [t.as_dict() for t in b.truth]
    assert a.conditions == b.conditions


def test_a_fresh_process_renders_the_same_bytes():
    """No hidden state: caches (noise bank, lighting, textures) and import order do not change the output."""
    rig = StereoRig.zed2i(width=640, height=360)
    synthesize(rig, 5)  # warm every cache in this process first
    here = _digest(synthesize(rig, 21))
    proc = subprocess.run([sys.executable, "-c", DIGEST, "21"], cwd=ROOT, capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == here
