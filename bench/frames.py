"""The frames every measurement of one bench run shares: sim stereo pairs, replayed like a side-by-side camera.

The sim renders each stack once (its clean render is cached) and each frame draws fresh sensor noise, so a
set of a few stacks gives distinct frames. They are rendered before any timing starts; the replay source
hands them to the loop's own Capture the way the `zed:` backend does (one side-by-side image split into two
eyes on every read), so the capture stage costs what it costs with a camera, minus the driver.

    frames = render_frames(stacks=4, per_stack=2)         # list of SimFrame
    capture = replay_capture(frames)                      # edge_runtime.capture.Capture, on demand
    frame = capture.next_frame(timeout_s=1.0)             # StereoFrame(left, right, t_capture, seq, truth)
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edge_runtime.capture import Backend, Capture, split_side_by_side
from edge_runtime.config import load_config

FIRST_SEED = 7  # the default config's scene seed first, then the next ones


@dataclass(frozen=True)
class SimFrame:
    """One rendered stereo pair, kept side by side as a camera delivers it: (H, 2W, 3) uint8 BGR."""

    side_by_side: np.ndarray
    truth: Any

    @property
    def left(self) -> np.ndarray:
        return self.side_by_side[:, : self.side_by_side.shape[1] // 2]


def render_frames(stacks: int = 4, per_stack: int = 2, first_seed: int = FIRST_SEED, rig: str = "zed2i") -> list[SimFrame]:
    """`stacks` scenes x `per_stack` noise draws each, rendered by sim.live.LiveStack with the named sim rig
    (calib.sim_rig.RIGS: "zed2i", ideal, so rectify passes its frames through; "distorted", a real remap)."""
    from calib.sim_rig import sim_rig
    from sim.live import LiveStack

    camera = sim_rig(rig)
    frames = []
    for seed in range(first_seed, first_seed + stacks):
        stack = LiveStack(seed=seed, rig=camera)
        for _ in range(per_stack):
            left, right, truth = stack.frame()
            frames.append(SimFrame(np.concatenate((left, right), axis=1), truth))
    return frames


def save_frames(frames: list[SimFrame], path: Path) -> Path:
    """Write the side-by-side images to one .npy (truth is not kept); for a child process to replay."""
    np.save(path, np.stack([f.side_by_side for f in frames]))
    return path


def load_frames(path: Path) -> list[SimFrame]:
    """Frames written by save_frames."""
    return [SimFrame(sbs, None) for sbs in np.load(path)]


class ReplayBackend(Backend):
    """Rendered frames in a loop, split like a side-by-side camera, stamped on delivery."""

    def __init__(self, frames: list[SimFrame]):
        if not frames:
            raise ValueError("replay needs at least one frame")
        self.frames = frames
        self._i = 0

    def read(self) -> tuple[np.ndarray, np.ndarray, float, Any]:
        """The next frame of the set (wrapping around)."""
        frame = self.frames[self._i % len(self.frames)]
        self._i += 1
        left, right = split_side_by_side(frame.side_by_side)
        return left, right, time.monotonic(), frame.truth


def replay_capture(frames: list[SimFrame]) -> Capture:
    """A started, on-demand Capture over the frames, with the default config's source settings."""
    return Capture(ReplayBackend(frames), load_config().source, name="replay").start()
