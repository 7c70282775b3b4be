"""The live camera source for the loop: a stereo stream of one stack that changes as cartons are picked.

The clean render of the stack is cached; each frame only draws new sensor noise, so the stream runs far
faster than the loop needs. Taking a carton away (`remove`, or `pick_at` a point on its face) marks the
render stale, and the next frame shows the stack without it (and whatever was behind it).

    stack = LiveStack(seed=3)                       # `sim?seed=3` as a source URL
    left, right, truth = stack.frame()              # uint8 BGR pairs, LiveTruth
    truth.cartons[0].face_centre_world_m            # where to put the suction cup
    stack.surface_at((1.1, 1.52, 0.8))              # carton id whose front face is there, or None
    stack.pick_at(truth.cartons[0].face_centre_world_m)   # -> that carton's id; gone from later frames

Thread-safe: the firmware emulator calls surface_at/remove from its own thread.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from sim.effects import Conditions
from sim.errors import SimError
from sim.rig import StereoRig
from sim.scene import SceneConfig, generate_scene
from sim.stereo import StereoCamera, StereoRender, render_stereo
from sim.truth import CartonTruth

# How the suction cup meets a face: it seals when its centre is within the face (kept this far from the
# edges, about half a 50 mm cup) and at most SEAL_REACH_M in front of the face, or pressed in by up to
# twice that (the bellows compress).
EDGE_MARGIN_M = 0.015
SEAL_REACH_M = 0.015


@dataclass(frozen=True, eq=False)
class LiveTruth:
    """The truth of one live frame: the cartons still in the stack (ignore-flagged ones included)."""

    seq: int  # frame number, from 0
    scene_seed: int
    cartons: list[CartonTruth]
    removed: tuple[int, ...]  # carton ids taken so far, in order

    @property
    def labelled(self) -> list[CartonTruth]:
        """Cartons a detector should find in the left image."""
        return [c for c in self.cartons if not c.left.ignore]

    def __iter__(self):
        return iter(self.cartons)

    def __len__(self) -> int:
        return len(self.cartons)


class LiveStack:
    """A synthetic stack in front of the rig, seen frame after frame, losing cartons as they are picked."""

    def __init__(
        self,
        seed: int = 0,
        conditions: str | Conditions = "cold",
        width: int = 1280,
        height: int = 720,
        distance_m: float | None = None,
        rig: StereoRig | None = None,
        config: SceneConfig | None = None,
    ):
        self.rig = rig if rig is not None else StereoRig.zed2i(width=int(width), height=int(height))
        if isinstance(conditions, str):
            conditions = Conditions.preset(conditions)
        self.conditions = conditions
        if config is None:
            near, far = (1.0, 2.0) if distance_m is None else (float(distance_m), float(distance_m))
            config = SceneConfig(distance_m=(near, far), keep_hidden=True)
        self.seed = int(seed)
        self.scene = generate_scene(self.rig, self.seed, config)
        self._rng = np.random.default_rng([self.seed, 0x11FE])
        self._lock = threading.Lock()
        self._removed: list[int] = []
        self._render: StereoRender | None = None
        self._camera: StereoCamera | None = None
        self.frames = 0
        self.renders = 0  # clean re-renders (first frame and after each pick)

    # -- the stream --

    def frame(self) -> tuple[np.ndarray, np.ndarray, LiveTruth]:
        """The next stereo pair (left, right uint8 BGR (H, W, 3)) and its truth."""
        render, camera = self._current()
        left, right = camera.capture(self._rng)
        with self._lock:
            truth = LiveTruth(self.frames, self.seed, render.truth, tuple(self._removed))
            self.frames += 1
        return left, right, truth

    def truth(self) -> LiveTruth:
        """The truth of the stack as it is now (renders it if it changed)."""
        render, _ = self._current()
        with self._lock:
            return LiveTruth(self.frames, self.seed, render.truth, tuple(self._removed))

    def _current(self) -> tuple[StereoRender, StereoCamera]:
        with self._lock:
            render, camera, removed = self._render, self._camera, list(self._removed)
        if render is not None and camera is not None:
            return render, camera
        render = render_stereo(self.rig, self.scene.without(removed))
        camera = StereoCamera(self.rig, render, self.conditions, lens_seed=self.seed)
        with self._lock:
            if self._removed == removed:  # nothing picked meanwhile: keep it
                self._render, self._camera = render, camera
                self.renders += 1
        return render, camera

    # -- picking --

    @property
    def remaining(self) -> list[int]:
        """Ids of the cartons still in the stack."""
        with self._lock:
            gone = set(self._removed)
        return [c.carton_id for c in self.scene.cartons if c.carton_id not in gone]

    def remove(self, carton_id: int) -> bool:
        """Take a carton out of the stack; False if it was already gone. Unknown ids are an error."""
        carton_id = int(carton_id)
        self.scene.carton(carton_id)  # raises SimError for an unknown id
        with self._lock:
            if carton_id in self._removed:
                return False
            self._removed.append(carton_id)
            self._render, self._camera = None, None
        return True

    def surface_at(self, xyz_world_m, tol_m: float = SEAL_REACH_M) -> int | None:
        """The id of the carton whose front face a suction cup at this point would seal on, or None."""
        point = np.asarray(xyz_world_m, dtype=np.float64).reshape(1, 3)
        if not np.all(np.isfinite(point)):
            raise SimError(f"surface_at needs a finite point, got {xyz_world_m!r}")
        best, best_off = None, np.inf
        with self._lock:
            gone = set(self._removed)
        for carton in self.scene.cartons:
            if carton.carton_id in gone:
                continue
            across, off_plane, up = carton.front_face_coordinates(point)
            within = (abs(across) <= carton.size_m[0] / 2 - EDGE_MARGIN_M
                      and abs(up) <= carton.size_m[2] / 2 - EDGE_MARGIN_M)
            if within and -2 * tol_m <= off_plane <= tol_m and abs(off_plane) < best_off:
                best, best_off = carton.carton_id, abs(off_plane)
        return best

    def pick_at(self, xyz_world_m, tol_m: float = SEAL_REACH_M) -> int | None:
        """Grip whatever carton face is at this point and take it away; its id, or None if nothing was there."""
        carton_id = self.surface_at(xyz_world_m, tol_m)
        if carton_id is not None:
            self.remove(carton_id)
        return carton_id
