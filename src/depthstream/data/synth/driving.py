"""The KITTI-like ``driving`` scene: a street of boxes, cylinders and ellipsoids on a plane.

World frame: ``x`` right, ``y`` down (gravity), ``z`` forward along the street; the road
surface is the plane ``y = 0`` and the street runs along ``z`` (straight; the "gentle
turns" of the drive are the camera's smooth weaving and yaw within its lane). Metres.

Scene (all deterministic functions of the seed; moving cars also of the frame index):

* road ``|x| < 5.5`` (asphalt from ``skimage.data.gravel``, dashed centre line and solid
  edge lines), raised sidewalks ``5.5 < |x| < 8.5`` 0.15 m high (procedural paving on
  top, concrete kerb faces), grass (``skimage.data.grass``) beyond;
* building facades (axis-aligned boxes, brick from ``skimage.data.brick`` or procedural
  plaster, with window grids) at varying set-backs, lengths and heights, with gaps;
* parked cars along both kerbs and moving cars (oncoming lane and ahead in the ego lane),
  each three boxes (wheels, body, cabin) whose texture moves with the car;
* poles (vertical cylinders) and trees (cylinder trunk + ellipsoid crown);
* sky where nothing is hit (depth 0) and beyond ``far`` metres ahead of the camera.

Textures are looked up with world-space coordinates (relative to each car for cars, so
they move with it), mip-mapped by the pixel footprint. Shading is view-independent
(Lambertian sun plus hemispherical ambient, a little distance haze), so stereo pairs and
consecutive frames agree up to occlusions, moving objects and resampling. No shadows.

Rendering exploits the structure of the scene and of the camera, which is *level* (only
yaw): every image column is a vertical plane of rays sharing one horizontal direction.
Per column the horizontal 2-D ray is intersected once with every footprint (rectangle,
circle) to give an interval ``[t_in, t_out]``; per pixel only the vertical slab test
remains, evaluated for the few primitives whose rows can be hit in that column (per row
tile). Ray parameters are camera z-depths because the ray direction is ``R K⁻¹ (u, v, 1)``.
:meth:`DrivingScene.intersect` is the general (any ray) counterpart used for LiDAR
simulation and to check the renderer. Written by hand: no library ray-casts analytic
primitives in PyTorch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from depthstream.data.synth.textures import (
    TextureAtlas,
    filtered_box,
    filtered_pulse_train,
    noise_texture,
    photo_texture,
    stripe_texture,
    tile_texture,
    with_contrast,
)
from depthstream.geometry import scale_intrinsics

#: KITTI ``P_rect_02`` of 2011_09_26 and the size it belongs to ``(height, width)``.
KITTI_K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])
KITTI_SIZE = (375, 1242)

CAMERA_HEIGHT = 1.65
BASELINE = 0.54
ROAD_HALF_WIDTH = 5.5
SIDEWALK_OUTER = 8.5
SIDEWALK_HEIGHT = 0.15
LANE_X = 1.75
TEXTURE_SIZE = 256

# materials: name -> (colour, texel size in metres)
_MATERIALS = {
    "asphalt": ((0.36, 0.36, 0.37), 0.012),
    "paving": ((0.62, 0.60, 0.57), 0.008),
    "concrete": ((0.66, 0.66, 0.64), 0.010),
    "brick": ((0.70, 0.42, 0.33), 0.006),
    "plaster": ((0.85, 0.82, 0.74), 0.020),
    "grass": ((0.30, 0.44, 0.20), 0.006),
    "leaves": ((0.22, 0.38, 0.15), 0.012),
    "bark": ((0.36, 0.27, 0.19), 0.004),
    "metal": ((0.55, 0.57, 0.60), 0.010),
    "paint": ((0.90, 0.90, 0.90), 0.030),
    "glass": ((0.16, 0.18, 0.21), 0.030),
    "rubber": ((0.07, 0.07, 0.07), 0.020),
}
MATERIALS = {name: i for i, name in enumerate(_MATERIALS)}

_FACADE_TINTS = [
    (1.0, 1.0, 1.0),
    (1.0, 0.92, 0.80),
    (0.90, 0.95, 1.0),
    (0.95, 0.85, 0.75),
    (0.80, 0.80, 0.78),
    (1.0, 0.97, 0.90),
]
_CAR_COLOURS = [
    (0.92, 0.92, 0.92),
    (0.70, 0.72, 0.75),
    (0.12, 0.12, 0.13),
    (0.65, 0.10, 0.10),
    (0.15, 0.25, 0.55),
    (0.35, 0.36, 0.38),
    (0.85, 0.80, 0.65),
]
_GLASS = torch.tensor([0.13, 0.15, 0.19])
_MARKING = torch.tensor([0.88, 0.88, 0.85])
_HAZE = torch.tensor([0.86, 0.89, 0.93])
_ZENITH = torch.tensor([0.38, 0.56, 0.85])
MISS = 1e30  # ray parameter of "no hit" inside the renderer (anything >= MISS_TEST)
MISS_TEST = 1e20


def driving_intrinsics(height: int, width: int) -> np.ndarray:
    """KITTI's left colour camera intrinsics scaled to ``(height, width)`` (``(3, 3)`` float64)."""
    K = torch.from_numpy(KITTI_K).unsqueeze(0)
    return scale_intrinsics(K, width / KITTI_SIZE[1], height / KITTI_SIZE[0])[0].numpy()


def _driving_textures(rng: np.random.Generator) -> list[np.ndarray]:
    s = TEXTURE_SIZE
    tex = {
        "asphalt": with_contrast(photo_texture("gravel", s), 0.45),
        "paving": tile_texture(s, rng, tiles=8),
        "concrete": noise_texture(s, rng, contrast=0.12),
        "brick": with_contrast(photo_texture("brick", s), 0.9),
        "plaster": noise_texture(s, rng, contrast=0.10, beta=2.4),
        "grass": with_contrast(photo_texture("grass", s), 0.8),
        "leaves": with_contrast(np.flip(photo_texture("grass", s), axis=1).copy(), 1.0),
        "bark": stripe_texture(s, rng, periods=20),
        "metal": noise_texture(s, rng, contrast=0.06),
        "paint": noise_texture(s, rng, contrast=0.25),
        "glass": noise_texture(s, rng, contrast=0.05),
        "rubber": noise_texture(s, rng, contrast=0.05),
    }
    # textures carry their material's colour (albedo = texture · per-object tint)
    return [
        tex[name] * np.asarray(colour, dtype=np.float32) for name, (colour, _) in _MATERIALS.items()
    ]


@dataclass
class _PrimSet:
    """Primitives in numpy (float64) before upload: geometry + shading attributes."""

    boxes: list  # [x0, x1, y0, y1, z0, z1]
    cyls: list  # [cx, cz, r, y0, y1]
    ells: list  # [cx, cy, cz, rh, rv]
    box_attr: list  # [mat_side, mat_top, r, g, b, uvo_x, uvo_y, uvo_z, windows, circ]
    cyl_attr: list
    ell_attr: list

    @staticmethod
    def empty() -> _PrimSet:
        return _PrimSet([], [], [], [], [], [])


def _attr(
    mat_side: str, mat_top: str, tint, uvo=(0.0, 0.0, 0.0), windows: bool = False, circ: float = 1.0
) -> list:
    return [MATERIALS[mat_side], MATERIALS[mat_top], *tint, *uvo, float(windows), circ]


@dataclass
class DrivingWorld:
    """The primitives of one frame inside the active window, as tensors on the scene device.

    ``attr`` rows follow the order boxes, cylinders, ellipsoids, then one row for the
    ground. Columns: ``mat_side, mat_top, tint(3), uv_origin(3), windows, circ, dynamic,
    ellipsoid centre(3), 1/r_h², 1/r_v²`` (the last five zero for other primitives).
    """

    boxes: Tensor  # (Nb, 6)
    cyls: Tensor  # (Nc, 5)
    ells: Tensor  # (Ne, 5)
    attr: Tensor  # (Nb + Nc + Ne + 1, 16)
    z_lo: float
    z_hi: float

    def __post_init__(self) -> None:
        # transposed copies: gathers along dim 1 give contiguous per-pixel attributes
        self.attr_t = self.attr[:, :11].T.contiguous()  # (11, P)
        self.quad_t = self.attr[:, 11:].T.contiguous()  # (5, P) ellipsoid centre, 1/r²


class DrivingScene:
    """A seeded KITTI-like street and a camera drive through it (see the module docstring).

    Args:
        seed: layout, textures and trajectory seed.
        num_frames: length of the drive; the street is built long enough for it.
        device: where rendering tensors live (CUDA works when available).
        far: metres ahead of the camera where the world ends (sky beyond).
        far_back: metres behind the camera still present (for :meth:`intersect`).
    """

    name = "driving"
    unit = "m"
    baseline = BASELINE
    _split_k = 8  # row tiles with more candidates than this are halved (while >= 8 rows)

    def __init__(
        self,
        seed: int,
        num_frames: int,
        device: str | torch.device = "cpu",
        far: float = 100.0,
        far_back: float = 50.0,
    ) -> None:
        self.seed = int(seed)
        self.num_frames = int(num_frames)
        self.device = torch.device(device)
        self.far = float(far)
        self.far_back = float(far_back)
        # one random stream per kind of object and side: each is generated front to back
        # along the street, so a longer sequence only appends to a shorter one's layout
        streams = [np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(12)]
        self._trajectory(streams[0])
        z_min = -self.far_back - 30.0
        z_max = float(self._z[-1]) + self.far + 30.0
        static = _PrimSet.empty()
        for k, side in enumerate((-1, 1)):
            self._buildings(static, streams[1 + k], side, z_min, z_max)
            self._poles(static, streams[3 + k], side, z_min, z_max)
            self._trees(static, streams[5 + k], side, z_min, z_max)
            self._parked_cars(static, streams[7 + k], side, z_min, z_max)
        self._sidewalks(static, z_min, z_max)
        self._moving_cars(streams[9], streams[10], z_min, z_max)
        self._static = static
        rng_light = streams[11]
        elevation = rng_light.uniform(0.6, 1.0)
        azimuth = rng_light.uniform(-2.4, 2.4)
        self.sun = torch.tensor(
            [
                math.cos(elevation) * math.sin(azimuth),
                -math.sin(elevation),
                math.cos(elevation) * math.cos(azimuth),
            ],
            device=self.device,
        )
        self.atlas = TextureAtlas(_driving_textures(rng_light), device=self.device)
        self.mat_inv_texel = torch.tensor(
            [1.0 / t for _, t in _MATERIALS.values()], device=self.device
        )
        self._upload_static()
        self._world_cache: dict[
            int, DrivingWorld
        ] = {}  # a few recent frames (views render in threads)

    # ------------------------------------------------------------------ layout
    def _trajectory(self, rng: np.random.Generator) -> None:
        f = np.arange(self.num_frames + 1)
        period = rng.uniform(30.0, 80.0)
        speed = 1.0 + 0.3 * np.sin(2 * np.pi * f / period + rng.uniform(0, 2 * np.pi))
        z = np.concatenate([[0.0], np.cumsum(speed[:-1])])[: self.num_frames]
        a1, l1, p1 = rng.uniform(0.25, 0.45), rng.uniform(40.0, 70.0), rng.uniform(0, 2 * np.pi)
        a2, l2, p2 = rng.uniform(0.05, 0.12), rng.uniform(20.0, 35.0), rng.uniform(0, 2 * np.pi)
        x = LANE_X + a1 * np.sin(2 * np.pi * z / l1 + p1) + a2 * np.sin(2 * np.pi * z / l2 + p2)
        dxdz = a1 * 2 * np.pi / l1 * np.cos(2 * np.pi * z / l1 + p1) + a2 * 2 * np.pi / l2 * np.cos(
            2 * np.pi * z / l2 + p2
        )
        self._z, self._x, self._yaw = z, x, np.arctan(dxdz)

    def _buildings(
        self, ps: _PrimSet, rng: np.random.Generator, side: int, z_min: float, z_max: float
    ) -> None:
        z = z_min
        while z < z_max:
            if rng.random() < 0.22:  # a gap, sometimes with a building further back
                gap = rng.uniform(4.0, 14.0)
                if rng.random() < 0.6:
                    self._building(ps, rng, side, z + 0.5, z + gap - 0.5, rng.uniform(14.0, 24.0))
                z += gap
                continue
            length = rng.uniform(8.0, 26.0)
            self._building(ps, rng, side, z, z + length, rng.uniform(0.0, 3.0))
            z += length + (rng.uniform(0.2, 1.5) if rng.random() < 0.5 else 0.0)

    def _building(
        self,
        ps: _PrimSet,
        rng: np.random.Generator,
        side: int,
        z0: float,
        z1: float,
        setback: float,
    ) -> None:
        inner = SIDEWALK_OUTER + setback
        depth = rng.uniform(8.0, 16.0)
        height = rng.uniform(6.0, 22.0)
        x0, x1 = sorted((side * inner, side * (inner + depth)))
        mat = "brick" if rng.random() < 0.45 else "plaster"
        tint = np.array(_FACADE_TINTS[rng.integers(len(_FACADE_TINTS))]) * rng.uniform(0.85, 1.08)
        uvo = rng.uniform(0.0, 3.0, size=3)
        ps.boxes.append([x0, x1, -height, 0.0, z0, z1])
        ps.box_attr.append(_attr(mat, "concrete", tint, uvo, windows=True))

    def _sidewalks(self, ps: _PrimSet, z_min: float, z_max: float) -> None:
        for side in (-1, 1):
            x0, x1 = sorted((side * ROAD_HALF_WIDTH, side * SIDEWALK_OUTER))
            ps.boxes.append([x0, x1, -SIDEWALK_HEIGHT, 0.0, z_min, z_max])
            ps.box_attr.append(_attr("concrete", "paving", (1.0, 1.0, 1.0)))

    def _poles(
        self, ps: _PrimSet, rng: np.random.Generator, side: int, z_min: float, z_max: float
    ) -> None:
        tile_metal = TEXTURE_SIZE * _MATERIALS["metal"][1]
        z = z_min + rng.uniform(0.0, 20.0)
        while z < z_max:
            r, h = rng.uniform(0.07, 0.12), rng.uniform(4.0, 8.0)
            ps.cyls.append([side * rng.uniform(5.75, 6.0), z, r, -h, -SIDEWALK_HEIGHT])
            circ = max(1, round(2 * np.pi * r / tile_metal)) * tile_metal
            ps.cyl_attr.append(
                _attr("metal", "metal", np.full(3, rng.uniform(0.8, 1.1)), circ=circ)
            )
            z += rng.uniform(15.0, 35.0)

    def _trees(
        self, ps: _PrimSet, rng: np.random.Generator, side: int, z_min: float, z_max: float
    ) -> None:
        tile_bark = TEXTURE_SIZE * _MATERIALS["bark"][1]
        z = z_min + rng.uniform(0.0, 10.0)
        while z < z_max:
            if rng.random() < 0.75:
                x = side * rng.uniform(6.6, 7.6)
                r, h = rng.uniform(0.12, 0.22), rng.uniform(2.0, 3.2)
                ps.cyls.append([x, z, r, -h, -SIDEWALK_HEIGHT])
                circ = max(1, round(2 * np.pi * r / tile_bark)) * tile_bark
                ps.cyl_attr.append(_attr("bark", "bark", (1.0, 1.0, 1.0), circ=circ))
                rh, rv = rng.uniform(1.2, 2.2), rng.uniform(1.4, 2.6)
                ps.ells.append(
                    [
                        x + rng.uniform(-0.3, 0.3),
                        -(h + 0.7 * rv),
                        z + rng.uniform(-0.3, 0.3),
                        rh,
                        rv,
                    ]
                )
                tint = np.array([1.0, 1.0, 1.0]) * rng.uniform(0.8, 1.15) + rng.uniform(
                    -0.08, 0.08, size=3
                )
                ps.ell_attr.append(_attr("leaves", "leaves", tint, rng.uniform(0, 5, size=3)))
            z += rng.uniform(8.0, 25.0)

    @staticmethod
    def _car_boxes(rng: np.random.Generator) -> tuple[list, list]:
        """Three boxes of a car in its own frame (centre of the footprint at the origin)."""
        length, width = rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.9)
        body_top = -rng.uniform(0.95, 1.1)
        cabin_top = body_top - rng.uniform(0.42, 0.58)
        colour = np.array(_CAR_COLOURS[rng.integers(len(_CAR_COLOURS))]) * rng.uniform(0.9, 1.05)
        cabin_len = length * rng.uniform(0.5, 0.6)
        cabin_off = -length * rng.uniform(0.02, 0.1)
        w2, l2 = width / 2, length / 2
        boxes = [
            [-w2 + 0.05, w2 - 0.05, -0.32, 0.0, -l2 + 0.35, l2 - 0.35],
            [-w2, w2, body_top, -0.28, -l2, l2],
            [
                -w2 + 0.08,
                w2 - 0.08,
                cabin_top,
                body_top,
                cabin_off - cabin_len / 2,
                cabin_off + cabin_len / 2,
            ],
        ]
        attrs = [
            _attr("rubber", "rubber", (1.0, 1.0, 1.0)),
            _attr("paint", "paint", colour),
            _attr("glass", "paint", colour),
        ]
        return boxes, attrs

    def _parked_cars(
        self, ps: _PrimSet, rng: np.random.Generator, side: int, z_min: float, z_max: float
    ) -> None:
        z = z_min
        while z < z_max:
            z += rng.uniform(0.8, 3.0) if rng.random() < 0.7 else rng.uniform(6.0, 20.0)
            boxes, attrs = self._car_boxes(rng)
            half = boxes[1][5]
            cx, cz = side * (ROAD_HALF_WIDTH - 1.05) + rng.uniform(-0.1, 0.1), z + half
            for b, a in zip(boxes, attrs):
                ps.boxes.append([b[0] + cx, b[1] + cx, b[2], b[3], b[4] + cz, b[5] + cz])
                a = list(a)
                a[5:8] = [cx, 0.0, cz]
                ps.box_attr.append(a)
            z = cz + half

    def _moving_cars(
        self,
        rng_oncoming: np.random.Generator,
        rng_ahead: np.random.Generator,
        z_min: float,
        z_max: float,
    ) -> None:
        """Cars as ``(x, z0, v)`` with centre ``z0 + v·frame``: oncoming and ahead in the ego lane."""
        cars = []
        z = z_min
        while z < z_max + 1.6 * self.num_frames:  # oncoming lane, v < 0: they come from far ahead
            z += rng_oncoming.uniform(15.0, 60.0)
            cars.append(
                (
                    -LANE_X + rng_oncoming.uniform(-0.2, 0.2),
                    z,
                    -rng_oncoming.uniform(0.8, 1.6),
                    *self._car_boxes(rng_oncoming),
                )
            )
        z = rng_ahead.uniform(12.0, 30.0)  # ahead of the camera, at least as fast as it ever drives
        while z < z_max:
            cars.append(
                (
                    LANE_X + rng_ahead.uniform(-0.15, 0.15),
                    z,
                    rng_ahead.uniform(1.35, 1.6),
                    *self._car_boxes(rng_ahead),
                )
            )
            z += rng_ahead.uniform(25.0, 80.0)
        self._cars = cars

    def _upload_static(self) -> None:
        dev, ps = self.device, self._static

        def t(rows: list, width: int) -> Tensor:
            return torch.tensor(
                np.asarray(rows, dtype=np.float64).reshape(-1, width),
                dtype=torch.float32,
                device=dev,
            )

        self._sb, self._sc, self._se = t(ps.boxes, 6), t(ps.cyls, 5), t(ps.ells, 5)
        self._sba, self._sca, self._sea = t(ps.box_attr, 10), t(ps.cyl_attr, 10), t(ps.ell_attr, 10)
        car_boxes, car_attr, car_x, car_z0, car_v = [], [], [], [], []
        for x, z0, v, boxes, attrs in self._cars:
            for b, a in zip(boxes, attrs):
                car_boxes.append(b)
                car_attr.append(a)
                car_x.append(x)
                car_z0.append(z0)
                car_v.append(v)
        self._cb, self._ca = t(car_boxes, 6), t(car_attr, 10)
        self._cx = torch.tensor(car_x, dtype=torch.float32, device=dev)
        self._cz0 = torch.tensor(car_z0, dtype=torch.float64, device=dev)
        self._cv = torch.tensor(car_v, dtype=torch.float64, device=dev)

    # ------------------------------------------------------------------ cameras
    def pose(self, frame: int) -> np.ndarray:
        """``(4, 4)`` float64 ``T_world_cam`` of the left camera at ``frame``."""
        self._check_frame(frame)
        yaw = self._yaw[frame]
        c, s = math.cos(yaw), math.sin(yaw)
        T = np.eye(4)
        T[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
        T[:3, 3] = [self._x[frame], -CAMERA_HEIGHT, self._z[frame]]
        return T

    def right_pose(self, frame: int) -> np.ndarray:
        """``T_world_cam`` of the right camera: the left one moved ``+baseline`` along its x axis."""
        T = self.pose(frame)
        T[:3, 3] += T[:3, 0] * self.baseline
        return T

    def intrinsics(self, height: int, width: int) -> np.ndarray:
        """KITTI intrinsics at ``(height, width)``."""
        return driving_intrinsics(height, width)

    def _check_frame(self, frame: int) -> None:
        if not 0 <= frame < self.num_frames:
            raise ValueError(f"frame {frame} is outside the sequence (0..{self.num_frames - 1})")

    # ------------------------------------------------------------------ world
    def world(self, frame: int) -> DrivingWorld:
        """The primitives present at ``frame``: static ones plus moving cars at their
        position, restricted to ``[z_cam - far_back, z_cam + far]`` (boxes are clipped)."""
        self._check_frame(frame)
        cached = self._world_cache.get(frame)
        if cached is not None:
            return cached
        z_cam = float(self._z[frame])
        z_lo, z_hi = z_cam - self.far_back, z_cam + self.far
        dz = (self._cz0 + self._cv * frame).float()
        cars = self._cb.clone()
        cars[:, 0:2] += self._cx[:, None]
        cars[:, 4:6] += dz[:, None]
        car_attr = self._ca.clone()
        car_attr[:, 5] = self._cx
        car_attr[:, 7] = dz
        boxes = torch.cat([self._sb, cars])
        box_attr = torch.cat([self._sba, car_attr])
        dynamic = torch.cat(
            [
                torch.zeros(len(self._sb), device=self.device),
                torch.ones(len(cars), device=self.device),
            ]
        )
        keep = (boxes[:, 5] > z_lo) & (boxes[:, 4] < z_hi)
        boxes, box_attr, dynamic = boxes[keep].clone(), box_attr[keep], dynamic[keep]
        boxes[:, 4].clamp_(min=z_lo)
        boxes[:, 5].clamp_(max=z_hi)
        kc = (self._sc[:, 1] > z_lo) & (self._sc[:, 1] < z_hi)
        ke = (self._se[:, 2] > z_lo) & (self._se[:, 2] < z_hi)
        # the ground's material is grass; the shader switches to asphalt on the road
        ground = torch.tensor(
            [[MATERIALS["grass"], MATERIALS["grass"], 1, 1, 1, 0, 0, 0, 0, 1]],
            device=self.device,
            dtype=torch.float32,
        )
        attr = torch.cat([box_attr, self._sca[kc], self._sea[ke], ground])
        dyn = torch.cat(
            [dynamic, torch.zeros(int(kc.sum()) + int(ke.sum()) + 1, device=self.device)]
        )
        ells = self._se[ke]
        quadric = torch.zeros(len(attr), 5, device=self.device)  # ellipsoid centre, 1/r_h², 1/r_v²
        n_ext = len(boxes) + int(kc.sum())
        quadric[n_ext : n_ext + len(ells)] = torch.cat(
            [ells[:, :3], 1.0 / ells[:, 3:5] ** 2], dim=1
        )
        world = DrivingWorld(
            boxes, self._sc[kc], ells, torch.cat([attr, dyn[:, None], quadric], dim=1), z_lo, z_hi
        )
        if len(self._world_cache) >= 4:
            self._world_cache.pop(next(iter(self._world_cache)), None)
        self._world_cache[frame] = world
        return world

    # ------------------------------------------------------------------ general rays
    def intersect(self, origins: Tensor, directions: Tensor, frame: int) -> Tensor:
        """First hit of arbitrary rays with the scene at ``frame``.

        Args:
            origins: ``(N, 3)`` world-space ray origins (outside every solid).
            directions: ``(N, 3)`` unit directions.
            frame: selects the time (positions of the moving cars) and the active window.

        Returns:
            ``(N,)`` distance ``t`` along the direction to the first hit, ``inf`` where the
            ray leaves the world (sky, beyond the window).
        """
        world = self.world(frame)
        o_all = origins.to(self.device, torch.float32)
        d_all = directions.to(self.device, torch.float32)
        prims = len(world.boxes) + len(world.cyls) + len(world.ells) + 1
        chunk = max(256, 1_500_000 // prims)
        out = []
        for i in range(0, len(o_all), chunk):
            out.append(self._intersect_chunk(world, o_all[i : i + chunk], d_all[i : i + chunk]))
        return torch.cat(out) if out else torch.empty(0, device=self.device)

    @staticmethod
    def _intersect_chunk(world: DrivingWorld, o: Tensor, d: Tensor) -> Tensor:
        inf = torch.tensor(float("inf"), device=o.device)
        eps = 1e-5
        ox, oy, oz = (o[:, i : i + 1] for i in range(3))
        dx, dy, dz = (d[:, i : i + 1] for i in range(3))
        # ground plane y = 0 inside the window
        tg = torch.where(dy > 1e-9, -oy / dy.clamp(min=1e-9), inf)
        zg = oz + tg * dz
        best = torch.where((tg > eps) & (zg >= world.z_lo) & (zg <= world.z_hi), tg, inf).squeeze(1)
        inv = 1.0 / torch.where(d.abs() < 1e-12, torch.full_like(d, 1e-12), d)
        ix, iy, iz = (inv[:, i : i + 1] for i in range(3))

        def slab(lo: Tensor, hi: Tensor, org: Tensor, inv_d: Tensor) -> tuple[Tensor, Tensor]:
            a, b = (lo - org) * inv_d, (hi - org) * inv_d
            return torch.minimum(a, b), torch.maximum(a, b)

        def closest(t_enter: Tensor, t_exit: Tensor) -> Tensor:
            hit = (t_enter <= t_exit) & (t_enter > eps)
            return torch.where(hit, t_enter, inf).amin(dim=1) if t_enter.shape[1] else best

        b = world.boxes
        if len(b):
            xn, xf = slab(b[:, 0], b[:, 1], ox, ix)
            yn, yf = slab(b[:, 2], b[:, 3], oy, iy)
            zn, zf = slab(b[:, 4], b[:, 5], oz, iz)
            t_in = torch.maximum(torch.maximum(xn, yn), zn)
            t_out = torch.minimum(torch.minimum(xf, yf), zf)
            best = torch.minimum(best, closest(t_in, t_out))
        c = world.cyls
        if len(c):
            qx, qz = ox - c[:, 0], oz - c[:, 1]
            a = (dx * dx + dz * dz).clamp(min=1e-12)
            tc = -(dx * qx + dz * qz) / a  # closest approach in the ground plane (stable form)
            px, pz = qx + tc * dx, qz + tc * dz
            disc = (c[:, 2] ** 2 - (px * px + pz * pz)) / a
            sq = disc.clamp(min=0).sqrt()
            t_in, t_out = tc - sq, tc + sq
            t_in = torch.where(disc > 0, t_in, inf)
            yn, yf = slab(c[:, 3], c[:, 4], oy, iy)
            best = torch.minimum(best, closest(torch.maximum(t_in, yn), torch.minimum(t_out, yf)))
        e = world.ells
        if len(e):
            sx, sy, sz = 1.0 / e[:, 3], 1.0 / e[:, 4], 1.0 / e[:, 3]
            qx, qy, qz = (ox - e[:, 0]) * sx, (oy - e[:, 1]) * sy, (oz - e[:, 2]) * sz
            px, py, pz = dx * sx, dy * sy, dz * sz
            a = px * px + py * py + pz * pz
            tc = -(px * qx + py * qy + pz * qz) / a
            mx, my, mz = qx + tc * px, qy + tc * py, qz + tc * pz
            disc = (1.0 - (mx * mx + my * my + mz * mz)) / a
            t_hit = tc - disc.clamp(min=0).sqrt()
            t_hit = torch.where((disc > 0) & (t_hit > eps), t_hit, inf)
            best = torch.minimum(best, t_hit.amin(dim=1))
        return best

    # ------------------------------------------------------------------ rendering
    def render(
        self,
        frame: int,
        side: str = "left",
        height: int = 192,
        width: int = 640,
        lighting: bool = True,
    ) -> dict[str, Tensor]:
        """Render one view of ``frame``.

        Args:
            frame: frame index.
            side: ``"left"`` or ``"right"`` camera of the stereo rig.
            height, width: image size; intrinsics are :func:`driving_intrinsics`.
            lighting: shade with sun and ambient light and haze; ``False`` gives the albedo.

        Returns:
            dict with ``rgb`` ``(H, W, 3)`` float in ``[0, 1]``, ``depth`` ``(H, W)`` z-depth
            in metres (0 = sky), ``moving`` ``(H, W)`` bool (pixels on moving cars).
        """
        if side not in ("left", "right"):
            raise ValueError(f"side must be 'left' or 'right', got {side!r}")
        T = self.pose(frame) if side == "left" else self.right_pose(frame)
        K = self.intrinsics(height, width)
        return self.render_view(frame, T, K, height, width, lighting=lighting)

    def render_view(
        self,
        frame: int,
        T_world_cam: np.ndarray,
        K: np.ndarray,
        height: int,
        width: int,
        lighting: bool = True,
    ) -> dict[str, Tensor]:
        """Render the scene at ``frame`` from any *level* camera (rotation about ``y`` only).

        Returns the dict of :meth:`render`.
        """
        R = np.asarray(T_world_cam, dtype=np.float64)[:3, :3]
        yaw = math.atan2(R[0, 2], R[2, 2])
        c, s = math.cos(yaw), math.sin(yaw)
        if np.abs(R - np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])).max() > 1e-6:
            raise ValueError("DrivingScene renders level cameras only (rotation about the y axis)")
        origin = [float(v) for v in np.asarray(T_world_cam)[:3, 3]]
        fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
        world = self.world(frame)
        vis = self._visibility(world, origin, yaw, fx, fy, cx, cy, height, width)
        return self._shade(world, vis, lighting, 0.5 * (fx + fy))

    def _visibility(
        self,
        world: DrivingWorld,
        origin: list[float],
        yaw: float,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
        H: int,
        W: int,
    ) -> dict:
        """Nearest hit per pixel of a level camera: ``t`` (z-depth, ``>= MISS`` where nothing
        is hit) and which surface it is.

        Per column: footprint intervals of every extrusion and ellipsoid, the rows each
        can cover, and the (at most ``K``) candidates of the column. Per row tile: the
        vertical slab (extrusions) or the exact quadric (ellipsoids) for the candidates
        of that tile, reduced with ``amin``; the winner's slot rides in the low mantissa
        bits of the float32 ray parameter (positive floats order like their bit patterns),
        so no ``argmin`` is needed. Everything is float arithmetic: on CPU, comparisons,
        ``where`` and gathers cost an order of magnitude more than arithmetic.
        """
        dev = self.device
        ox, oy, oz = origin
        xn = (torch.arange(W, device=dev, dtype=torch.float32) - cx) / fx
        yn = (torch.arange(H, device=dev, dtype=torch.float32) - cy) / fy
        yn = torch.where(yn == 0, torch.full_like(yn, -1e-7), yn)  # the horizon row counts as above
        yinv = 1.0 / yn
        c, s = math.cos(yaw), math.sin(yaw)
        hx, hz = xn * c + s, c - xn * s  # horizontal ray direction per column (W,)
        forward = bool((hz > 0).all())  # then nothing behind the camera plane can be hit

        def safe_inv(h: Tensor) -> Tensor:
            return 1.0 / torch.where(h.abs() < 1e-12, torch.full_like(h, 1e-12), h)

        ihx, ihz = safe_inv(hx)[:, None], safe_inv(hz)[:, None]
        # --- extrusions (boxes, vertical cylinders): 2-D footprint intervals per column
        b, cyl = world.boxes, world.cyls
        bi = (b[:, 5] > oz).nonzero().squeeze(1) if forward else torch.arange(len(b), device=dev)
        ci = (
            (cyl[:, 1] + cyl[:, 2] > oz).nonzero().squeeze(1)
            if forward
            else torch.arange(len(cyl), device=dev)
        )
        b, cyl = b[bi], cyl[ci]
        battr = world.attr[bi]
        tx0, tx1 = (b[:, 0] - ox) * ihx, (b[:, 1] - ox) * ihx
        tz0, tz1 = (b[:, 4] - oz) * ihz, (b[:, 5] - oz) * ihz
        txn, tzn = torch.minimum(tx0, tx1), torch.minimum(tz0, tz1)
        b_in = torch.maximum(txn, tzn)
        b_out = torch.minimum(torch.maximum(tx0, tx1), torch.maximum(tz0, tz1))
        xface = (txn > tzn).float()  # entered through an x face (else a z face)
        b_nx = -torch.sign(hx)[:, None] * xface
        b_nz = -torch.sign(hz)[:, None] * (1.0 - xface)
        s_x = oz + b_in.clamp(max=1e6) * hz[:, None] - battr[:, 7]  # along an x face: z
        s_z = ox + b_in.clamp(max=1e6) * hx[:, None] - battr[:, 5]  # along a z face: x
        b_s = s_z + xface * (s_x - s_z)
        c_in, c_out, c_nx, c_nz = self._circles(cyl[:, 0], cyl[:, 1], cyl[:, 2], ox, oz, hx, hz)
        cattr = world.attr[len(world.boxes) + ci]
        c_s = (torch.atan2(c_nz, c_nx) / (2 * math.pi) + 0.5) * cattr[:, 9]
        e_in = torch.cat([b_in, c_in], 1)
        e_out = torch.cat([b_out, c_out], 1)
        e_top = torch.cat([b[:, 2], cyl[:, 3]])
        A, B = e_top - oy, torch.cat([b[:, 3], cyl[:, 4]]) - oy
        e_gid = torch.cat([bi, len(world.boxes) + ci]).float()
        v_lo, v_hi, e_ok = self._row_ranges(e_in, e_out, A, B, fy, cy, H)
        # per-column candidate table: the extrusions whose rows are visible in this column
        cand = self._candidates(e_ok, None)
        t_ext = torch.full((H, W), MISS, device=dev)
        k_ext = torch.zeros((H, W), dtype=torch.int32, device=dev)
        table = torch.zeros(6, W, device=dev)  # rows: t_in, n_x, n_z, s, top y, global id
        if cand is not None:
            sel, idx = cand  # (W, K)
            g = lambda x: x.gather(1, idx)  # noqa: E731
            c_tin = (
                g(e_in).masked_fill(~sel, float("inf")).clamp(min=0.0) + 0.0
            )  # no -0.0 (bit trick)
            c_tout, c_vlo, c_vhi = g(e_out), g(v_lo).masked_fill(~sel, H + 1.0), g(v_hi)
            c_A, c_B = A[idx], B[idx]
            # (5, K, W) per candidate: A, B, t_in, t_out, first row; and the last row
            slab = torch.stack([c_A, c_B, c_tin, c_tout]).transpose(1, 2).contiguous()
            vlo_t, vhi_t = c_vlo.T.contiguous(), c_vhi.T.contiguous()
            table = torch.stack(
                [
                    c_tin,
                    g(torch.cat([b_nx, c_nx], 1)),
                    g(torch.cat([b_nz, c_nz], 1)),
                    g(torch.cat([b_s, c_s], 1)),
                    e_top[idx],
                    e_gid[idx],
                ]
            ).reshape(6, -1)
        # --- ellipsoids: bounding cylinders give the candidate rows, exact test per pixel
        ell = world.ells
        li = (
            (ell[:, 2] + ell[:, 3] > oz).nonzero().squeeze(1)
            if forward
            else torch.arange(len(ell), device=dev)
        )
        ell = ell[li]
        l_in, l_out, _, _ = self._circles(ell[:, 0], ell[:, 2], ell[:, 3], ox, oz, hx, hz)
        lv_lo, lv_hi, l_ok = self._row_ranges(
            l_in, l_out, ell[:, 1] - ell[:, 4] - oy, ell[:, 1] + ell[:, 4] - oy, fy, cy, H
        )
        t_ell = torch.full((H, W), MISS, device=dev)
        g_ell = torch.zeros((H, W), device=dev)
        ell_rows = (0, 0)
        lcand = self._candidates(l_ok, None)
        if lcand is not None:
            lsel, lidx = lcand
            rows = lv_lo[l_ok].min(), lv_hi[l_ok].max()
            r0, r1 = int(rows[0].clamp(min=0)), int(rows[1].clamp(max=H - 1)) + 1
            ell_rows = (r0, r1)
            # in coordinates scaled to the unit sphere: q = (o - c) / r, d = (hx, yn, hz) / r
            e = ell[lidx]  # (W, K, 5)
            irh, irv = 1.0 / e[..., 3], 1.0 / e[..., 4]
            qx = ((ox - e[..., 0]) * irh).masked_fill(~lsel, 1e3)  # padding: far away, a miss
            qy, qz = (oy - e[..., 1]) * irv, (oz - e[..., 2]) * irh
            dx, dz = hx[:, None] * irh, hz[:, None] * irh
            la, lb = dx * dx + dz * dz, dx * qx + dz * qz
            T = lambda x: x.T.contiguous().unsqueeze(1)  # noqa: E731  (W, K) -> (K, 1, W)
            dy = yn[r0:r1].view(1, -1, 1) * T(irv)  # (K, R, W)
            q_y = T(qy)
            a = T(la) + dy * dy
            tc = -(T(lb) + dy * q_y) / a
            mx, my, mz = (
                T(qx) + tc * T(dx),
                q_y + tc * dy,
                T(qz) + tc * T(dz),
            )  # closest point (stable form)
            disc = (1.0 - (mx * mx + my * my + mz * mz)) / a
            th = tc - disc.clamp(min=0).sqrt()
            th = torch.maximum(th, -disc * 1e30)  # no real root: a miss
            th = torch.maximum(th, (1e-4 - th) * 1e30)  # behind the camera: a miss
            best, slot = self._argmin_slot(th)
            t_ell[r0:r1] = best
            g_ell[r0:r1] = (len(world.boxes) + len(world.cyls) + li[lidx]).float().T.gather(0, slot)
        # --- row tiles over the extrusion candidates
        if cand is not None:
            horizon = int(min(max(math.floor(cy) + 1, 0), H))
            tile = 48
            # tiles never straddle the horizon; a tile with many candidates (near the
            # horizon, where far objects pile up) is split while that saves work
            stack = [(r, min(r + tile, horizon)) for r in range(0, horizon, tile)]
            stack += [(r, min(r + tile, H)) for r in range(horizon, H, tile)]
            stack.reverse()
            while stack:
                r0, r1 = stack.pop()
                m = (vlo_t < r1) & (vhi_t >= r0)  # (K, W): candidates with rows in the tile
                k = int(m.sum(dim=0).max())
                if k == 0:
                    continue
                if k > self._split_k and r1 - r0 >= 8:
                    mid = (r0 + r1) // 2
                    stack += [(mid, r1), (r0, mid)]
                    continue
                kidx = torch.topk(m.to(torch.float32), k, dim=0, sorted=False)[1]  # (Kt, W)
                sub = slab.gather(1, kidx.unsqueeze(0).expand(4, -1, -1)).unsqueeze(
                    2
                )  # (4, Kt, 1, W)
                near, farc = (sub[0], sub[1]) if r0 >= horizon else (sub[1], sub[0])
                yi = yinv[r0:r1].view(1, -1, 1)
                enter = torch.maximum(near * yi, sub[2])
                leave = torch.minimum(farc * yi, sub[3])
                th = torch.maximum(enter, (enter - leave) * 1e30)  # empty slab interval: a miss
                best, slot = self._argmin_slot(th)
                t_ext[r0:r1] = best
                k_ext[r0:r1] = kidx.gather(0, slot)
        # --- ground plane y = 0 (rows below the horizon, inside the window)
        tg_row = torch.where(yn > 0, -oy * yinv, torch.full_like(yn, MISS))
        zg = oz + tg_row[:, None] * hz[None, :]
        tg = torch.maximum(tg_row[:, None], (zg - world.z_hi) * 1e30)
        t = torch.minimum(torch.minimum(t_ext, t_ell), tg)
        hit = t < MISS_TEST
        fhit = hit.float()
        k_col = table.shape[1] // W
        col = table.index_select(
            1, (torch.arange(W, device=dev, dtype=torch.int32).view(1, W) * k_col + k_ext).reshape(-1)
        ).view(6, H, W)
        # kinds as 0/1 floats (extrusions win ties); a side is hit where t equals t_in
        fext = (t_ext == t).float() * fhit
        fell = (t_ell == t).float() * (fhit - fext)
        fside = (col[0] >= t * (1.0 - 1e-6)).float() * fext
        ground_gid = float(len(world.boxes) + len(world.cyls) + len(world.ells))
        gid = (
            (fext * (col[5] - ground_gid) + fell * (g_ell - ground_gid) + ground_gid)
            .round_()
            .to(torch.int32)  # int32 indices gather faster
        )
        return {
            "t_hit": t * fhit,
            "hit": hit,
            "fhit": fhit,
            "fext": fext,
            "fside": fside,
            "fell": fell,
            "fground": fhit - fext - fell,
            "gid": gid,
            "col": col,
            "horizon": int(min(max(math.floor(cy) + 1, 0), H)),
            "ell_rows": ell_rows,
            "yn": yn,
            "hx": hx,
            "hz": hz,
            "origin": origin,
        }

    @staticmethod
    def _argmin_slot(values: Tensor) -> tuple[Tensor, Tensor]:
        """``(min, argmin)`` over dim 0 of non-negative float32 ``(K, ...)`` values, the index
        carried in the low mantissa bits (ties within ``2^bits`` ulp go to the lower index,
        and the returned value is that entry's, so depth and surface id always agree)."""
        k = values.shape[0]
        if k == 1:
            return values[0], torch.zeros(values.shape[1:], dtype=torch.long, device=values.device)
        bits = max(1, math.ceil(math.log2(k)))
        mask = (1 << bits) - 1
        slots = torch.arange(k, dtype=torch.int32, device=values.device).view(
            -1, *([1] * (values.dim() - 1))
        )
        keys = (values.contiguous().view(torch.int32) & ~mask) | slots
        slot = (keys.amin(dim=0) & mask).long()
        # the value at the chosen slot (a gather over one slice, not a second reduction over
        # all K); it is the minimum up to those 2^bits ulp
        return values.gather(0, slot.unsqueeze(0)).squeeze(0), slot

    @staticmethod
    def _circles(
        ccx: Tensor, ccz: Tensor, r: Tensor, ox: float, oz: float, hx: Tensor, hz: Tensor
    ) -> tuple[Tensor, ...]:
        """Column rays against circles: ``(t_in, t_out, n_x, n_z)`` each ``(W, N)``, miss = (inf, -inf)."""
        qx, qz = ox - ccx, oz - ccz
        a = (hx * hx + hz * hz)[:, None]
        tc = -(hx[:, None] * qx + hz[:, None] * qz) / a  # closest approach (stable form)
        px, pz = qx + tc * hx[:, None], qz + tc * hz[:, None]
        disc = (r * r - (px * px + pz * pz)) / a
        sq = disc.clamp(min=0).sqrt()
        hit = disc > 0
        t_in = torch.where(hit, tc - sq, torch.full_like(tc, float("inf")))
        t_out = torch.where(hit, tc + sq, torch.full_like(tc, -float("inf")))
        tt = torch.where(hit, t_in, torch.zeros_like(t_in))
        nx = (qx + tt * hx[:, None]) / r
        nz = (qz + tt * hz[:, None]) / r
        return t_in, t_out, nx, nz

    @staticmethod
    def _row_ranges(
        t_in: Tensor, t_out: Tensor, A: Tensor, B: Tensor, fy: float, cy: float, H: int
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Rows a column ray plane can hit for a vertical extent ``[A, B]`` (relative to the
        camera height) over the interval ``[t_in, t_out]``: ``y_n ∈ [A/t, B/t]`` for some ``t``."""
        ta = t_in.clamp(min=1e-4)
        ok = t_out > ta
        tb = torch.where(ok, t_out, ta + 1.0)
        lo = torch.where(A < 0, A / ta, A / tb).clamp(-1e4, 1e4)
        hi = torch.where(B > 0, B / ta, B / tb).clamp(-1e4, 1e4)
        v_lo = torch.ceil(cy + fy * lo - 0.01)
        v_hi = torch.floor(cy + fy * hi + 0.01)
        ok = ok & (v_hi >= 0) & (v_lo <= H - 1) & (v_hi >= v_lo)
        return v_lo, v_hi, ok

    @staticmethod
    def _candidates(ok: Tensor, valid: Tensor | None) -> tuple[Tensor, Tensor] | None:
        """Per column (row of ``ok``) the entries that are true (and ``valid``): ``(sel, idx)``
        both ``(W, K)``, ``K`` the largest count, ``sel`` false on padding; None if empty."""
        if ok.shape[1] == 0:
            return None
        if valid is not None:
            ok = ok & valid
        k = int(ok.sum(dim=1).max())
        if k == 0:
            return None
        sel, idx = torch.topk(ok.to(torch.float32), k, dim=1, sorted=False)
        return sel > 0, idx

    def _shade(
        self, world: DrivingWorld, vis: dict, lighting: bool, focal: float
    ) -> dict[str, Tensor]:
        """Shade the visible surfaces: texture (world-space UV, mip level from the pixel
        footprint), windows and lane markings, sun + ambient + haze; sky elsewhere.

        Dense float arithmetic over the pixels (kinds as 0/1 float masks), restricted to
        the rows where a term can be non-zero (lane markings below the horizon, ellipsoid
        normals within the crowns' rows, sky above the lowest sky pixel)."""
        dev = self.device
        tt, fhit = vis["t_hit"], vis["fhit"]
        H, W = tt.shape
        hx, hz, yn = vis["hx"].view(1, W), vis["hz"].view(1, W), vis["yn"].view(H, 1)
        ox, oy, oz = vis["origin"]
        fside, fell = vis["fside"], vis["fell"]
        fflat = fhit - fside - fell  # ground and tops of extrusions: normal up
        px, py, pz = tt * hx + ox, tt * yn + oy, tt * hz + oz
        inv_dnorm = torch.rsqrt(hx * hx + hz * hz + yn * yn)  # (H, W)
        dist = tt / inv_dnorm
        footprint = dist * (1.0 / focal)  # metres per pixel across the ray
        gid = vis["gid"]
        attr = world.attr_t.index_select(1, gid.reshape(-1)).view(-1, H, W)  # (11, H, W)
        col = vis["col"]  # (6, H, W)
        # normals and texture coordinates: up and world (x, z) on ground and tops, tabulated
        # per column on sides (s along the face, y), gradient and triplanar on ellipsoids
        ux, uz = px - attr[5], pz - attr[7]
        nx, nz = fside * col[1], fside * col[2]
        ny = -fflat
        tu = torch.lerp(ux, col[3], fside)
        tv = torch.lerp(uz, py, fside)
        e0, e1 = vis["ell_rows"]
        if e1 > e0:
            a = world.quad_t.index_select(1, gid[e0:e1].reshape(-1)).view(5, e1 - e0, W)
            gx = (px[e0:e1] - a[0]) * a[3]
            gy = (py[e0:e1] - a[1]) * a[4]
            gz = (pz[e0:e1] - a[2]) * a[3]
            gn = torch.rsqrt(gx * gx + gy * gy + gz * gz + 1e-20) * fell[e0:e1]
            gx, gy, gz = gx * gn, gy * gn, gz * gn
            nx[e0:e1] += gx
            ny[e0:e1] += gy
            nz[e0:e1] += gz
            ax_, ay_, az_ = gx.abs(), gy.abs(), gz.abs()
            eu = torch.where(ax_ >= torch.maximum(ay_, az_), uz[e0:e1], ux[e0:e1])
            ev = torch.where(ay_ >= torch.maximum(ax_, az_), uz[e0:e1], py[e0:e1] - attr[6, e0:e1])
            fe = fell[e0:e1]
            tu[e0:e1] = torch.lerp(tu[e0:e1], eu, fe)
            tv[e0:e1] = torch.lerp(tv[e0:e1], ev, fe)
        # materials: side or top material; the ground row's is grass, asphalt on the road
        hr = vis["horizon"]
        froad = torch.zeros_like(tt)
        froad[hr:] = (px[hr:].abs() < ROAD_HALF_WIDTH).float() * vis["fground"][hr:]
        mat = torch.lerp(attr[0], attr[1], fflat) + froad * float(
            MATERIALS["asphalt"] - MATERIALS["grass"]
        )
        mat_i = mat.round().to(torch.int32).reshape(-1)
        cos_i = ((nx * hx + ny * yn + nz * hz) * -inv_dnorm).clamp_(min=0.03)  # incidence
        inv_texel = self.mat_inv_texel.index_select(0, mat_i).view(H, W)
        lod = torch.log2(footprint * inv_texel * torch.rsqrt(cos_i) + 1e-12)
        albedo = self.atlas.sample(
            mat_i,
            (tu * inv_texel).reshape(-1),
            (tv * inv_texel).reshape(-1),
            lod.reshape(-1),
            channels_first=True,
        )
        albedo = albedo.view(3, H, W) * attr[2:5]
        # windows on facades (box-filtered, so they do not alias), above 2.6 m and below the
        # roof. A camera below 2.6 m sees those heights only above its horizon (below it
        # every hit has y >= oy > -2.6), so only those rows are evaluated then
        fp_wall = footprint / cos_i
        wr = hr if oy > -2.6 else H  # rows that can show a window
        if wr > 0:
            w_py, w_col = py[:wr], col[:, :wr]
            win = filtered_pulse_train(w_col[3] * (1 / 3.0), 0.22, 0.78, fp_wall[:wr] * (1 / 3.0))
            win = win * filtered_pulse_train(w_py * (-1 / 3.2), 0.3, 0.78, footprint[:wr] * (1 / 3.2))
            storeys = (
                (-2.6 - w_py).clamp(0.0, 1e-3) * (w_py - w_col[4] - 0.8).clamp(0.0, 1e-3)
            ) * 1e6  # 1 inside, else 0
            win = win * (fside[:wr] * attr[8, :wr] * storeys)
            albedo[:, :wr] = torch.lerp(albedo[:, :wr], _GLASS.to(dev).view(3, 1, 1), win)
        # lane markings below the horizon: dashed centre line (3 m in 9 m) and solid edge lines
        if hr < H:
            gx_, fp = px[hr:], footprint[hr:]
            centre = filtered_box(gx_, -0.075, 0.075, fp) * filtered_pulse_train(
                pz[hr:] * (1 / 9.0), 0.0, 1.0 / 3.0, fp_wall[hr:] * (1 / 9.0)
            )
            edge = filtered_box(gx_.abs(), ROAD_HALF_WIDTH - 0.37, ROAD_HALF_WIDTH - 0.25, fp)
            mark = torch.maximum(centre, edge).mul_(froad[hr:] * 0.9)
            albedo[:, hr:] = torch.lerp(albedo[:, hr:], _MARKING.to(dev).view(3, 1, 1), mark)
        if lighting:
            sun = self.sun
            light = (
                (nx * sun[0] + ny * sun[1] + nz * sun[2])
                .clamp_(min=0.0)
                .mul_(0.75)
                .add_(ny, alpha=-0.18)
                .add_(0.42)
            )
            colour = torch.lerp(
                albedo * light, _HAZE.to(dev).view(3, 1, 1), 1.0 - torch.exp(dist * (-1.0 / 700.0))
            )
        else:
            colour = albedo
        # sky: a gradient with the elevation of the ray, where nothing is hit
        missed = (~vis["hit"]).any(dim=1)  # (H,) rows with sky
        sky_rows = int(missed.nonzero().max()) + 1 if bool(missed.any()) else 0
        if sky_rows:
            elev = (-yn[:sky_rows] * inv_dnorm[:sky_rows]).clamp(min=1e-6, max=1.0)
            w_sky = torch.exp(0.6 * torch.log(elev))
            sky = torch.lerp(_HAZE.to(dev).view(3, 1, 1), _ZENITH.to(dev).view(3, 1, 1), w_sky)
            colour[:, :sky_rows] = torch.lerp(sky, colour[:, :sky_rows], fhit[:sky_rows])
        rgb = colour.clamp_(0.0, 1.0).permute(1, 2, 0)  # a view: callers convert (to uint8) first
        moving = (attr[10] * fhit) > 0
        return {"rgb": rgb, "depth": tt, "moving": moving}
