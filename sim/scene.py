"""The stack generator: cartons on pallets (or in a rack bay), hard negatives, lights, floor and walls.

A Scene is plain data: cartons (with their pose, size and faces as Surfaces), props (everything that is
not a carton, each with a negative owner id), and the lamps. It is generated for a rig, deterministically
from a seed: the texel density of every face is chosen from its distance to that rig's camera.

Carton frame: origin at the box centre, x = width (world +X before rotation), y = depth (away from the
camera, world +Y), z = up. The front face is the y = -depth/2 face, its outward normal about world -Y.

    rig = StereoRig.zed2i()
    scene = generate_scene(rig, seed=7)
    scene.cartons[0].face_centre_world_m     # the grasp point of the first carton
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from sim import textures
from sim.errors import SimError
from sim.geometry import Surface, box_corners, box_surfaces, corner_index, sheet_surface
from sim.rig import StereoRig, invert_pose, make_pose, rotation_xyz_deg, transform_points

MIN_GAP_M = 0.001  # the least air between neighbouring cartons in a row
SUPPORTED_FRACTION = 0.6  # of a carton's footprint that must rest on cartons below it

# Prop owner ids are negative; -1 means "nothing" in an id buffer.
NO_OWNER = -1

# Sheet orientations (sheet x right, y down its face, z into it): lying on the floor facing up, and
# standing upright facing the camera (-Y).
FLOOR_SHEET = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
UPRIGHT_SHEET = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class SceneConfig:
    """What kind of stacks to generate. Ranges are (low, high); probabilities are per carton unless noted."""

    distance_m: tuple[float, float] = (0.8, 3.0)  # camera to the stack's front faces, along world Y
    max_width_m: float = 2.4  # the stack fits the gantry's X travel
    max_height_m: float = 2.0  # top of the stack above the floor
    carton_side_m: tuple[float, float] = (0.2, 0.6)
    rack_probability: float = 0.5  # per scene: a rack bay (uprights, beam) rather than a free-standing pallet
    missing_probability: float = 0.08  # front-row cartons pulled out, showing the row behind
    tilt_probability: float = 0.12  # top-layer cartons only: nothing rests on a tilted one
    dent_probability: float = 0.08
    negatives: tuple[int, int] = (2, 6)  # hard negatives per scene (crates, sacks, wrapped goods, labels, film)
    keep_hidden: bool = False  # build back-row cartons that nothing reveals (the live stack needs them)

    def __post_init__(self):
        lo, hi = self.distance_m
        if not 0.3 <= lo <= hi <= 8.0:
            raise SimError(f"scene distance_m must satisfy 0.3 <= low <= high <= 8, got {self.distance_m}")
        lo, hi = self.carton_side_m
        if not 0.05 <= lo <= hi <= 1.5:
            raise SimError(f"scene carton_side_m must satisfy 0.05 <= low <= high <= 1.5, got {self.carton_side_m}")
        if not 0.5 <= self.max_width_m <= 6.0 or not 0.3 <= self.max_height_m <= 4.0:
            raise SimError(f"scene max_width_m / max_height_m out of range: {self.max_width_m}, {self.max_height_m}")


@dataclass(eq=False)
class Carton:
    """One carton: pose, size, look, damage, and its faces."""

    carton_id: int
    size_m: np.ndarray  # (3,) width (x), depth (y), height (z)
    T_world_carton: np.ndarray  # (4, 4) box centre frame -> world
    layer: int
    row: int  # 0 = front row
    column: int
    tilted: bool = False
    dent_offsets_m: dict[int, np.ndarray] = field(default_factory=dict)  # corner index -> displacement (carton frame)
    surfaces: list[Surface] = field(default_factory=list)

    @property
    def dented(self) -> bool:
        return bool(self.dent_offsets_m)

    @property
    def face_centre_world_m(self) -> np.ndarray:
        """The centre of the front face (the suction grasp point), world metres (3,)."""
        return transform_points(self.T_world_carton, [[0.0, -self.size_m[1] / 2, 0.0]])[0]

    @property
    def face_normal_world(self) -> np.ndarray:
        """Outward unit normal of the front face, world frame (3,)."""
        return -self.T_world_carton[:3, 1]

    def corners_world_m(self) -> np.ndarray:
        """The 8 corners as built (dents included), world metres (8, 3)."""
        return transform_points(self.T_world_carton, box_corners(self.size_m, self.dent_offsets_m))

    def front_face_coordinates(self, xyz_world_m) -> tuple[float, float, float]:
        """(across, off, up) metres: a point relative to the front-face centre, `off` along the outward normal."""
        local = transform_points(invert_pose(self.T_world_carton), xyz_world_m)[0]
        return float(local[0]), float(-(local[1] + self.size_m[1] / 2)), float(local[2])


@dataclass(eq=False)
class Prop:
    """Anything that is not a carton: pallet, rack, floor, wall, or a hard negative."""

    owner: int  # < -1
    kind: str
    surfaces: list[Surface]
    hard_negative: bool = False


@dataclass(frozen=True)
class Lamp:
    position_world_m: tuple[float, float, float]
    power: float


@dataclass(eq=False)
class Scene:
    """A generated warehouse scene: the rig it was made for, cartons, props and lights."""

    seed: int
    kind: str  # 'pallet' or 'rack'
    cartons: list[Carton]
    props: list[Prop]
    lamps: list[Lamp]
    ambient: float
    camera_light: float  # a light on the gantry next to the camera (0 = off)
    camera_world_m: np.ndarray

    def __post_init__(self):
        key = self.lighting_key()
        for surface in self.all_surfaces():
            surface.set_lighting(self.shade, key)

    def lighting_key(self) -> tuple:
        """Everything shade() depends on, as a hashable value."""
        return (tuple(self.lamps), float(self.ambient), float(self.camera_light),
                tuple(float(v) for v in self.camera_world_m))

    def carton(self, carton_id: int) -> Carton:
        for carton in self.cartons:
            if carton.carton_id == carton_id:
                return carton
        raise SimError(f"no carton with id {carton_id} in scene (seed {self.seed})")

    def without(self, carton_ids) -> "Scene":
        """A copy of the scene with some cartons taken away (textures stay shared)."""
        gone = set(int(c) for c in carton_ids)
        kept = [c for c in self.cartons if c.carton_id not in gone]
        return dataclasses.replace(self, cartons=kept)

    def all_surfaces(self) -> list[Surface]:
        out = [s for c in self.cartons for s in c.surfaces]
        return out + [s for p in self.props for s in p.surfaces]

    def owner_kinds(self) -> dict[int, str]:
        kinds = {c.carton_id: "carton" for c in self.cartons}
        kinds.update({p.owner: p.kind for p in self.props})
        return kinds

    def shade(self, xyz_world_m: np.ndarray, normal_world: np.ndarray) -> np.ndarray:
        """Lambertian light gain at surface points (N, 3) with one normal (3,): ambient + lamps + camera light."""
        gain = np.full(len(xyz_world_m), self.ambient)
        for lamp in self.lamps:
            to_lamp = np.asarray(lamp.position_world_m) - xyz_world_m
            dist = np.linalg.norm(to_lamp, axis=1)
            cos = np.clip(to_lamp @ normal_world / dist, 0.0, None)
            gain += lamp.power * cos / (1.0 + (dist / 3.5) ** 2)
        if self.camera_light > 0:
            to_cam = self.camera_world_m - xyz_world_m
            dist = np.linalg.norm(to_cam, axis=1)
            cos = np.clip(to_cam @ normal_world / dist, 0.0, None)
            gain += self.camera_light * cos / (1.0 + (dist / 2.0) ** 2)
        return gain


# --- generation -------------------------------------------------------------------------------------


class _Densities:
    """Texel size for a surface so that one texel covers about one image pixel at its nearest point."""

    def __init__(self, rig: StereoRig):
        self.camera_world_m = rig.T_world_cam[:3, 3].copy()
        self.rad_per_px = 1.2 / rig.focal_px

    def texel_m(self, points_world_m: np.ndarray) -> float:
        dist = np.linalg.norm(np.asarray(points_world_m) - self.camera_world_m, axis=1).min()
        return float(np.clip(dist * self.rad_per_px, 0.0008, 0.03))

    def for_box(self, T_world_box: np.ndarray, size_m) -> callable:
        corners = transform_points(T_world_box, box_corners(size_m))
        faces = {"front": [0, 1, 4, 5], "back": [2, 3, 6, 7], "left": [0, 1, 2, 3], "right": [4, 5, 6, 7],
                 "top": [1, 3, 5, 7], "bottom": [0, 2, 4, 6]}
        texels = {name: self.texel_m(corners[idx]) for name, idx in faces.items()}
        return texels.__getitem__


def generate_scene(rig: StereoRig, seed: int, config: SceneConfig | None = None) -> Scene:
    """A random cold-store scene in front of the rig, the same for the same (rig, seed, config)."""
    config = config or SceneConfig()
    rng = np.random.default_rng([int(seed), 0x5CE7E])
    dens = _Densities(rig)
    cam = rig.T_world_cam[:3, 3]
    kind = "rack" if rng.random() < config.rack_probability else "pallet"
    front_y = cam[1] + rng.uniform(*config.distance_m)

    builder = _Builder(rng, dens, config)
    stack = builder.stack(cam, front_y)
    builder.floor_and_walls(cam, front_y, stack)
    if kind == "rack":
        builder.rack(front_y, stack)
    builder.negatives(cam, front_y, stack)

    lamps = [
        Lamp((float(cam[0] + rng.uniform(-2.0, 2.0)), float(rng.uniform(0.0, front_y + 0.8)),
              float(rng.uniform(4.0, 6.0))), float(rng.uniform(0.5, 1.3)))
        for _ in range(int(rng.integers(1, 4)))
    ]
    return Scene(
        seed=int(seed),
        kind=kind,
        cartons=builder.cartons,
        props=builder.props,
        lamps=lamps,
        ambient=float(rng.uniform(0.35, 0.6)),
        camera_light=float(rng.uniform(0.2, 0.6) if rng.random() < 0.5 else 0.0),
        camera_world_m=cam.copy(),
    )


@dataclass
class _StackExtent:
    x0: float
    x1: float
    top_z: float
    depth_m: float
    pallet_h: float


class _Builder:
    """Accumulates cartons and props while a scene is generated (one per scene)."""

    def __init__(self, rng, dens: _Densities, config: SceneConfig):
        self.rng, self.dens, self.config = rng, dens, config
        self.cartons: list[Carton] = []
        self.props: list[Prop] = []
        self._next_prop = -2
        self._next_carton = 0  # ids stay unique when an unsupported carton is taken away again

    def _prop(self, kind: str, surfaces: list[Surface], hard_negative: bool = False) -> int:
        owner = self._next_prop
        self._next_prop -= 1
        for s in surfaces:
            s.owner = owner
        self.props.append(Prop(owner, kind, surfaces, hard_negative))
        return owner

    def _seed(self) -> int:
        return int(self.rng.integers(2**31))

    # -- the stack --

    def stack(self, cam, front_y: float) -> _StackExtent:
        rng, cfg = self.rng, self.config
        n_pallets = 2 if (rng.random() < 0.35 and cfg.max_width_m >= 2.0) else 1
        pallet_w = float(rng.choice([1.0, 1.2]))
        pallet_d = float(rng.choice([0.8, 1.0, 1.2]))
        gap = rng.uniform(0.02, 0.1)
        total_w = min(n_pallets * pallet_w + (n_pallets - 1) * gap, cfg.max_width_m)
        if n_pallets * pallet_w + (n_pallets - 1) * gap > cfg.max_width_m:
            pallet_w = (total_w - (n_pallets - 1) * gap) / n_pallets
        centre_x = cam[0] + rng.uniform(-0.3, 0.3)
        half_room = cfg.max_width_m / 2
        lo, hi = cam[0] - half_room + total_w / 2, cam[0] + half_room - total_w / 2
        centre_x = float(np.clip(centre_x, min(lo, hi), max(lo, hi)))
        plastic = bool(rng.random() < 0.5)
        pallet_h = 0.15 if plastic else 0.144
        x0 = centre_x - total_w / 2
        top_z = pallet_h
        for p in range(n_pallets):
            px0 = x0 + p * (pallet_w + gap)
            self._pallet(px0, pallet_w, front_y, pallet_d, pallet_h, plastic)
            top_z = max(top_z, self._load(px0, pallet_w, front_y, pallet_d, pallet_h))
        return _StackExtent(x0, x0 + total_w, top_z, pallet_d, pallet_h)

    def _pallet(self, x0, width, front_y, depth, height, plastic: bool) -> None:
        seed = self._seed()
        size = (width, depth, height)
        T = make_pose(np.eye(3), (x0 + width / 2, front_y + 0.03 + depth / 2, height / 2))

        def texture_for(face):
            def make(w, h, texel_m):
                rng = np.random.default_rng([seed, textures.FACES.index(face)])
                if face in ("front", "back", "left", "right"):
                    return textures.pallet_front(rng, w, h, texel_m, plastic)
                return textures.wood_or_plastic(rng, w, h, texel_m, plastic)
            return make

        surfaces = box_surfaces(0, "pallet", T, size, texture_for, self.dens.for_box(T, size),
                                faces=("front", "left", "right", "top"))
        self._prop("pallet", surfaces)

    def _load(self, x0, width, front_y, depth, z0) -> float:
        """Stack layers of cartons on one pallet; returns the top height."""
        rng, cfg = self.rng, self.config
        side_lo, side_hi = cfg.carton_side_m
        top_target = rng.uniform(min(0.9, cfg.max_height_m), cfg.max_height_m)
        homogeneous = rng.random() < 0.6
        base = rng.uniform(side_lo, side_hi, 3)
        z = z0
        layers = []
        while True:
            w, d, h = base if homogeneous else rng.uniform(side_lo, side_hi, 3)
            h = min(h, side_hi)
            if z + h > top_target + 0.05 or z + h > cfg.max_height_m:
                break
            overhang = rng.uniform(0.0, 0.03)
            span = width + 2 * overhang
            widths, gaps = [], []
            while True:
                wi = float(w if homogeneous else rng.uniform(side_lo, side_hi))
                gap = float(rng.uniform(0.003, 0.025))
                if sum(widths) + sum(gaps) + wi > span:
                    break
                widths.append(wi)
                gaps.append(gap)
            if not widths:
                break
            slack = span - sum(widths) - sum(gaps[:-1])
            start_x = x0 - overhang + slack * rng.uniform(0.2, 0.8)
            n_rows = int(np.clip(np.floor((depth + 0.02) / d), 1, 3))
            layers.append((z, float(h), float(d), widths, gaps, n_rows, start_x))
            z += h + rng.uniform(0.0, 0.004)
        if not layers:
            return z0
        first_carton = len(self.cartons)
        hidden: list[tuple[int, tuple[float, float], tuple[float, float]]] = []  # (layer, x span, y span)
        # The top layer is often part-picked: columns missing from one end or here and there.
        top_missing = set()
        if rng.random() < 0.6:
            n_cols = len(layers[-1][3])
            k = int(rng.integers(1, max(2, n_cols)))
            top_missing = set(range(k)) if rng.random() < 0.5 else set(rng.choice(n_cols, size=k, replace=False).tolist())
        for li, (z, h, d, widths, gaps, n_rows, x) in enumerate(layers):
            top_layer = li == len(layers) - 1
            right_edge_m = [-np.inf] * n_rows  # per row: the furthest +X reach of the carton placed last
            for col, (wi, gap) in enumerate(zip(widths, gaps)):
                front_missing = False
                for row in range(n_rows):
                    missing = top_layer and col in top_missing and row == 0 and rng.random() < 0.85
                    if row == 0 and rng.random() < cfg.missing_probability:
                        missing = True
                    front_missing = front_missing or (row == 0 and missing)
                    # A back-row carton boxed in on every side can never be seen: skip it unless asked.
                    seen = top_layer or front_missing or col in (0, len(widths) - 1) or cfg.keep_hidden
                    y_row = front_y + row * (d + 0.005)
                    if not missing and (row == 0 or seen):
                        right_edge_m[row] = self._carton(x, wi, y_row, d, z, h, li, row, col,
                                                         right_edge_m[row], may_tilt=top_layer)
                    elif not missing:  # there, but never built: it still carries what is stacked on it
                        hidden.append((li, (x, x + wi), (y_row, y_row + d)))
                x += wi + gap
        self._drop_unsupported(first_carton, hidden)
        return layers[-1][0] + layers[-1][1]

    def _drop_unsupported(self, first: int, hidden: list) -> None:
        """Take away cartons (from index `first` on) left hanging over a pulled-out one, as a picked column: one
        stays only if the cartons in the layer below (built or hidden) carry SUPPORTED_FRACTION of its footprint."""
        def footprint(c: Carton):
            x, y = c.T_world_carton[0, 3], c.T_world_carton[1, 3]
            w, d = c.size_m[0] / 2, c.size_m[1] / 2
            return (x - w, x + w), (y - d, y + d)

        def overlap(a, b) -> float:
            return max(0.0, min(a[1], b[1]) - max(a[0], b[0]))

        mine = self.cartons[first:]
        supports: dict[int, list] = {}
        for layer, xs, ys in hidden:
            supports.setdefault(layer, []).append((xs, ys))
        kept: list[Carton] = []
        for carton in sorted(mine, key=lambda c: c.layer):
            xs, ys = footprint(carton)
            if carton.layer > 0:
                carried = sum(overlap(xs, bx) * overlap(ys, by) for bx, by in supports.get(carton.layer - 1, []))
                if carried < SUPPORTED_FRACTION * (xs[1] - xs[0]) * (ys[1] - ys[0]):
                    continue
            kept.append(carton)
            supports.setdefault(carton.layer, []).append((xs, ys))
        survivors = {id(c) for c in kept}
        self.cartons[first:] = [c for c in mine if id(c) in survivors]  # creation order (and ids) kept

    def _carton(self, x_left, width, y_front, depth, z_bottom, height, layer, row, col, clear_of_x_m: float,
                may_tilt: bool) -> float:
        """Place one carton clear of its left neighbour (which reaches clear_of_x_m); returns its own +X reach.

        Only a carton with nothing on it may tilt (one in the top layer); a tilted one rests on its lowest
        corner. Cartons never pass through each other.
        """
        rng, cfg = self.rng, self.config
        w = width - rng.uniform(0.0, 0.006)
        h = height - rng.uniform(0.0, 0.008)
        d = depth
        tilted = bool(rng.random() < cfg.tilt_probability) and may_tilt
        yaw = rng.normal(0.0, 1.2)
        roll = rng.uniform(-5.0, 5.0) if tilted else rng.normal(0.0, 0.3)
        pitch = rng.uniform(-4.0, 4.0) if tilted else rng.normal(0.0, 0.3)
        push_back = abs(rng.normal(0.0, 0.012)) if rng.random() < 0.7 else rng.uniform(0.0, 0.05)
        centre = (x_left + width / 2 + rng.normal(0, 0.004), y_front + push_back + d / 2, z_bottom + h / 2)
        T = make_pose(rotation_xyz_deg(pitch, roll, yaw), centre)
        corners = transform_points(T, box_corners((w, d, h)))
        T[0, 3] += max(0.0, clear_of_x_m + MIN_GAP_M - corners[:, 0].min())  # a yaw or a nudge could touch it
        T[2, 3] += z_bottom - corners[:, 2].min()  # resting on the layer below, never sunk into it
        dents = {}
        if rng.random() < cfg.dent_probability:
            sx = float(rng.choice([-1, 1]))
            corner = corner_index((sx, -1, 1))
            dents[corner] = np.array([-sx * rng.uniform(0.01, 0.04), rng.uniform(0.01, 0.04), -rng.uniform(0.01, 0.05)])
        style = textures.carton_style(rng)
        carton_id = self._next_carton
        self._next_carton += 1

        def texture_for(face):
            return lambda w_px, h_px, texel_m: textures.cardboard(style, face, w_px, h_px, texel_m)

        size = np.array([w, d, h])
        surfaces = box_surfaces(carton_id, "carton", T, size, texture_for, self.dens.for_box(T, size), dents,
                                faces=("front", "left", "right", "top", "bottom"))
        self.cartons.append(Carton(carton_id, size, T, layer, row, col, tilted, dents, surfaces))
        return float(transform_points(T, box_corners(size))[:, 0].max())

    # -- the room --

    def floor_and_walls(self, cam, front_y, stack: _StackExtent) -> None:
        rng = self.rng
        wall_y = front_y + stack.depth_m + rng.uniform(0.6, 3.0)
        self.wall_y = wall_y
        floor_seed, wall_seed = self._seed(), self._seed()
        y_near = cam[1] + 0.3
        floor_T = make_pose(FLOOR_SHEET, (cam[0], (y_near + wall_y) / 2, 0.0))
        size = (12.0, wall_y - y_near)
        self._prop("floor", [sheet_surface(0, "floor", floor_T, size, 0.01, lambda w, h, t: textures.concrete_floor(
            np.random.default_rng(floor_seed), w, h, t))])
        wall_T = make_pose(UPRIGHT_SHEET, (cam[0], wall_y, 3.0))
        self._prop("wall", [sheet_surface(0, "wall", wall_T, (12.0, 6.0), 0.012, lambda w, h, t: textures.wall_panels(
            np.random.default_rng(wall_seed), w, h, t))])

    def rack(self, front_y, stack: _StackExtent) -> None:
        rng = self.rng
        colour = str(rng.choice(["orange", "blue", "grey"]))
        beam_z = min(stack.top_z + rng.uniform(0.1, 0.35), 2.6)
        height = beam_z + rng.uniform(0.5, 1.2)
        for x in (stack.x0 - 0.12, stack.x1 + 0.04):
            for y in (front_y + 0.06, front_y + stack.depth_m - 0.02):
                self._steel((x + 0.04, y + 0.05, height / 2), (0.08, 0.1, height), colour, holes=True)
        width = stack.x1 - stack.x0 + 0.16
        beam_colour = "orange" if colour != "grey" else "grey"
        self._steel(((stack.x0 + stack.x1) / 2, front_y + 0.06 + 0.025, beam_z + 0.06), (width, 0.05, 0.12),
                    beam_colour, holes=False)

    def _steel(self, centre, size, colour, holes: bool) -> None:
        seed = self._seed()
        T = make_pose(np.eye(3), centre)

        def texture_for(face):
            return lambda w, h, t: textures.rack_steel(np.random.default_rng([seed, textures.FACES.index(face)]), w, h,
                                                       t, colour, holes and face == "front")

        surfaces = box_surfaces(0, "rack", T, size, texture_for, self.dens.for_box(T, size),
                                faces=("front", "left", "right", "top", "bottom"))
        self._prop("rack", surfaces, hard_negative=True)

    # -- hard negatives --

    def negatives(self, cam, front_y, stack: _StackExtent) -> None:
        rng = self.rng
        n = int(rng.integers(self.config.negatives[0], self.config.negatives[1] + 1))
        makers = [self._crates, self._crates, self._sacks, self._wrapped, self._labels, self._labels, self._film]
        for _ in range(n):
            makers[int(rng.integers(len(makers)))](cam, front_y, stack)

    def _beside(self, front_y, stack: _StackExtent, width: float) -> tuple[float, float]:
        """A floor spot (x centre, y front) left or right of the stack, clear of it and of the rack."""
        rng = self.rng
        if rng.random() < 0.5:
            x = stack.x0 - 0.25 - rng.uniform(0.0, 0.9) - width / 2
        else:
            x = stack.x1 + 0.2 + rng.uniform(0.0, 0.9) + width / 2
        return float(x), float(front_y + rng.uniform(-0.3, 1.0))

    def _crates(self, cam, front_y, stack) -> None:
        rng = self.rng
        size = (rng.uniform(0.35, 0.6), rng.uniform(0.3, 0.4), rng.uniform(0.2, 0.32))
        x, y = self._beside(front_y, stack, size[0])
        colour = textures.hsv_bgr(rng.choice([105, 0, 60, 20, 100]), rng.uniform(120, 230), rng.uniform(80, 200))
        seed = self._seed()
        surfaces = []
        for level in range(int(rng.integers(1, 5))):
            T = make_pose(rotation_xyz_deg(0, 0, rng.normal(0, 2)), (x, y + size[1] / 2, size[2] * (level + 0.5)))

            def texture_for(face, level=level):
                return lambda w, h, t: textures.crate_side(np.random.default_rng([seed, level]), w, h, t, colour)

            surfaces += box_surfaces(0, "crate", T, size, texture_for, self.dens.for_box(T, size),
                                     faces=("front", "left", "right", "top"))
        self._prop("crate", surfaces, hard_negative=True)

    def _sacks(self, cam, front_y, stack) -> None:
        rng = self.rng
        size = (rng.uniform(0.45, 0.7), rng.uniform(0.3, 0.45), rng.uniform(0.12, 0.2))
        x, y = self._beside(front_y, stack, size[0])
        seed = self._seed()
        surfaces = []
        z = 0.0
        for level in range(int(rng.integers(1, 6))):
            h = size[2] * rng.uniform(0.85, 1.1)
            T = make_pose(rotation_xyz_deg(rng.normal(0, 2), rng.normal(0, 3), rng.normal(0, 8)),
                          (x + rng.normal(0, 0.03), y + size[1] / 2, z + h / 2))
            # Sacks bulge: pull the bottom corners in, so the outline is not a clean box.
            bulge = {corner_index((sx, sy, -1)): np.array([-sx * 0.03, -sy * 0.02, 0.02])
                     for sx in (-1, 1) for sy in (-1, 1)}

            def texture_for(face, level=level):
                return lambda w, h, t: textures.sack(np.random.default_rng([seed, level]), w, h, t)

            surfaces += box_surfaces(0, "sack", T, (size[0], size[1], h), texture_for,
                                     self.dens.for_box(T, (size[0], size[1], h)), bulge,
                                     faces=("front", "left", "right", "top"))
            z += h * 0.92
        self._prop("sack", surfaces, hard_negative=True)

    def _wrapped(self, cam, front_y, stack) -> None:
        rng = self.rng
        size = (rng.uniform(0.9, 1.2), rng.uniform(0.8, 1.2), rng.uniform(0.8, 1.7))
        x, y = self._beside(front_y, stack, size[0])
        seed = self._seed()
        T = make_pose(rotation_xyz_deg(0, 0, rng.normal(0, 2)), (x, y + size[1] / 2, size[2] / 2))

        def texture_for(face):
            return lambda w, h, t: textures.wrapped_goods(np.random.default_rng([seed, textures.FACES.index(face)]),
                                                          w, h, t)

        self._prop("wrap", box_surfaces(0, "wrap", T, size, texture_for, self.dens.for_box(T, size),
                                        faces=("front", "left", "right", "top")), hard_negative=True)

    def _labels(self, cam, front_y, stack) -> None:
        """Loose shipping labels: dropped on the floor, or stuck to the pallet, the rack or the wall."""
        rng = self.rng
        surfaces = []
        for _ in range(int(rng.integers(1, 4))):
            size = (rng.uniform(0.08, 0.15), rng.uniform(0.05, 0.1))
            seed = self._seed()
            make = (lambda seed: lambda w, h, t: textures.to_u8(
                textures.barcode_label(np.random.default_rng(seed), w, h)))(seed)
            where = rng.random()
            if where < 0.55:  # dropped on the floor in front of the stack
                x = rng.uniform(stack.x0 - 0.8, stack.x1 + 0.8)
                y = front_y - rng.uniform(0.05, 0.8)
                R = FLOOR_SHEET @ rotation_xyz_deg(0, 0, rng.uniform(0, 180))
                T = make_pose(R, (x, y, 0.002))
            elif where < 0.8:  # stuck to the pallet's front
                x = rng.uniform(stack.x0 + size[0], stack.x1 - size[0])
                T = make_pose(UPRIGHT_SHEET @ rotation_xyz_deg(0, 0, rng.normal(0, 8)),
                              (x, front_y + 0.03 - 0.002, stack.pallet_h / 2))
                size = (size[0], min(size[1], stack.pallet_h * 0.8))
            else:  # on the cold-room wall
                x = rng.uniform(stack.x0 - 1.5, stack.x1 + 1.5)
                T = make_pose(UPRIGHT_SHEET @ rotation_xyz_deg(0, 0, rng.normal(0, 10)),
                              (x, self.wall_y - 0.002, rng.uniform(0.3, 2.0)))
            surfaces.append(sheet_surface(0, "label", T, size, self.dens.texel_m([T[:3, 3]]), make))
        self._prop("label", surfaces, hard_negative=True)

    def _film(self, cam, front_y, stack) -> None:
        """A sheet of torn stretch film hanging in front of part of the stack (see-through, never occludes)."""
        rng = self.rng
        width = rng.uniform(0.4, 1.2)
        height = rng.uniform(0.4, max(0.5, stack.top_z - 0.1))
        x = rng.uniform(stack.x0, max(stack.x0, stack.x1 - width)) + width / 2
        T = make_pose(UPRIGHT_SHEET, (x, front_y - rng.uniform(0.01, 0.04), stack.top_z - height / 2))
        seed = self._seed()
        surface = sheet_surface(0, "film", T, (width, height), self.dens.texel_m([T[:3, 3]]) * 2,
                                lambda w, h, t: textures.film(np.random.default_rng(seed), w, h, t), translucent=True)
        self._prop("film", [surface], hard_negative=True)
