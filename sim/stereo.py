"""A scene seen by the rig: both eyes rendered, the truth extracted, and the cold-store camera applied.

    rig = StereoRig.zed2i()
    sample = synthesize(rig, seed=12)                  # a fresh random scene under random conditions
    sample.left, sample.right                          # (720, 1280, 3) uint8 BGR
    sample.truth[0].face_centre_cam_m                  # grasp point of carton 0, left camera frame

For a static scene shown many times (the live source), keep the StereoRender and a StereoCamera: only the
sensor noise is drawn per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.effects import Conditions, Developed, develop
from sim.render import EyeRender, render_eye
from sim.errors import SimError
from sim.rig import EYES, StereoRig
from sim.scene import Scene, SceneConfig, generate_scene
from sim.truth import CartonTruth, carton_truth


@dataclass(eq=False)
class StereoRender:
    """Clean renders of a scene in both eyes, with the per-carton truth."""

    scene: Scene
    left: EyeRender
    right: EyeRender | None  # None when only the left eye was rendered (training images)
    truth: list[CartonTruth]

    @property
    def eyes(self) -> tuple[str, ...]:
        return EYES if self.right is not None else ("left",)

    def eye(self, name: str) -> EyeRender:
        render = self.left if name == "left" else self.right
        if render is None:
            raise SimError(f"the {name} eye was not rendered")
        return render

    def labelled(self, eye: str = "left") -> list[CartonTruth]:
        """The cartons a detector should find in this eye (ignore-flagged ones left out)."""
        return [t for t in self.truth if not t.eye(eye).ignore]


@dataclass(eq=False)
class StereoSample:
    """One captured stereo pair with its truth."""

    left: np.ndarray  # (H, W, 3) uint8 BGR
    right: np.ndarray | None
    render: StereoRender
    conditions: Conditions
    seed: int

    @property
    def truth(self) -> list[CartonTruth]:
        return self.render.truth


def render_stereo(rig: StereoRig, scene: Scene, eyes: tuple[str, ...] = EYES) -> StereoRender:
    """Render the scene in both eyes (or the left only) and extract the truth."""
    if "left" not in eyes:
        raise SimError(f"eyes must include 'left', got {eyes}")
    surfaces = scene.all_surfaces()
    renders = {eye: render_eye(rig, surfaces, eye) for eye in EYES if eye in eyes}
    return StereoRender(scene, renders["left"], renders.get("right"), carton_truth(rig, scene, renders))


def glare_sources_px(rig: StereoRig, scene: Scene, eye: str) -> np.ndarray:
    """Image positions (N, 2) of the scene's lamps in front of this eye (they may lie outside the image)."""
    lamps = np.array([lamp.position_world_m for lamp in scene.lamps], dtype=np.float64).reshape(-1, 3)
    xyz = rig.world_to_cam(lamps, eye)
    ahead = xyz[:, 2] > 0.1
    if not ahead.any():
        return np.zeros((0, 2))
    return rig.project(xyz[ahead], eye, distort=False)


class StereoCamera:
    """The cold-store camera over a clean StereoRender: deterministic effects once, noise per frame."""

    def __init__(self, rig: StereoRig, render: StereoRender, conditions: Conditions, lens_seed: int = 0):
        self.conditions = conditions
        self.developed: dict[str, Developed] = {
            eye: develop(
                render.eye(eye).image,
                render.eye(eye).depth_m,
                conditions,
                glare_px=glare_sources_px(rig, render.scene, eye),
                lens_seed=lens_seed * 2 + EYES.index(eye),
            )
            for eye in render.eyes
        }

    def capture(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray | None]:
        """One noisy exposure of both eyes (left, right) uint8 BGR; right is None for a left-only render."""
        left = self.developed["left"].sample(rng)
        right = self.developed["right"].sample(rng) if "right" in self.developed else None
        return left, right


def synthesize(
    rig: StereoRig,
    seed: int,
    config: SceneConfig | None = None,
    conditions: Conditions | None = None,
    eyes: tuple[str, ...] = EYES,
) -> StereoSample:
    """A random scene under random (or given) conditions; identical output for identical arguments."""
    rng = np.random.default_rng([int(seed), 0xC01D])
    scene = generate_scene(rig, seed, config)
    conditions = conditions if conditions is not None else Conditions.sample(rng)
    render = render_stereo(rig, scene, eyes)
    left, right = StereoCamera(rig, render, conditions, lens_seed=int(seed)).capture(rng)
    return StereoSample(left, right, render, conditions, int(seed))
