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

The parts: :mod:`.driving_layout` (street dimensions, materials, the seeded layout and the
motion of the camera and the cars), :mod:`.driving_visibility` (the per-column ray cast),
:mod:`.driving_shading` (texture, windows, markings, light, sky); this module holds the
camera rig and :class:`DrivingScene`, which assembles each frame's world from them.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from depthstream.data.synth.driving_layout import (
    _MATERIALS,
    MATERIALS,
    DrivingWorld,
    _driving_textures,
    moving_cars,
    static_layout,
    trajectory,
)
from depthstream.data.synth.driving_shading import _GLASS, shade  # noqa: F401  (_GLASS: tests)
from depthstream.data.synth.driving_visibility import argmin_slot, column_rays, level_visibility
from depthstream.data.synth.textures import TextureAtlas
from depthstream.geometry import scale_intrinsics

#: KITTI ``P_rect_02`` of 2011_09_26 and the size it belongs to ``(height, width)``.
KITTI_K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])
KITTI_SIZE = (375, 1242)

CAMERA_HEIGHT = 1.65
BASELINE = 0.54


def driving_intrinsics(height: int, width: int) -> np.ndarray:
    """KITTI's left colour camera intrinsics scaled to ``(height, width)`` (``(3, 3)`` float64)."""
    K = torch.from_numpy(KITTI_K).unsqueeze(0)
    return scale_intrinsics(K, width / KITTI_SIZE[1], height / KITTI_SIZE[0])[0].numpy()



class DrivingScene:
    """A seeded KITTI-like street and a camera drive through it (see the module docstring).

    Args:
        seed: layout, textures and trajectory seed.
        num_frames: length of the drive; the street is built long enough for it.
        device: where rendering tensors live (CUDA works when available).
        far: metres ahead of the camera where the world ends (sky beyond).
        far_back: metres behind the camera still present (for :meth:`intersect`).
        speed: the drive's mean speed in m per frame (a frame-rate change, moving cars
            included; :func:`~depthstream.data.synth.driving_layout.trajectory`); the
            default 1.0 is the standard drive.
        lowfreq_texture: contrast ``c`` of a low-frequency pattern multiplied into every
            material (``driving_layout._driving_textures``; its own random stream); the
            default 0 leaves the textures as they are.
    """

    name = "driving"
    unit = "m"
    baseline = BASELINE
    _split_k = 8  # row tiles with more candidates than this are halved (while >= 8 rows)
    _argmin_slot = staticmethod(argmin_slot)

    def __init__(
        self,
        seed: int,
        num_frames: int,
        device: str | torch.device = "cpu",
        far: float = 100.0,
        far_back: float = 50.0,
        speed: float = 1.0,
        lowfreq_texture: float = 0.0,
    ) -> None:
        if not speed > 0:
            raise ValueError(f"the drive's speed must be positive (m per frame), got {speed!r}")
        self.seed = int(seed)
        self.num_frames = int(num_frames)
        self.device = torch.device(device)
        self.far = float(far)
        self.far_back = float(far_back)
        # one random stream per kind of object and side: each is generated front to back
        # along the street, so a longer sequence only appends to a shorter one's layout
        streams = [np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(12)]
        self._z, self._x, self._yaw = trajectory(streams[0], self.num_frames, speed)
        z_min = -self.far_back - 30.0
        z_max = float(self._z[-1]) + self.far + 30.0
        self._static = static_layout(streams, z_min, z_max)
        self._cars = moving_cars(
            streams[9], streams[10], z_min, z_max, self.num_frames, speed
        )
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
        self.atlas = TextureAtlas(
            _driving_textures(rng_light, lowfreq_texture, (self.seed, 13)), device=self.device
        )
        self.mat_inv_texel = torch.tensor(
            [1.0 / t for _, t in _MATERIALS.values()], device=self.device
        )
        self._upload_static()
        self._world_cache: dict[
            int, DrivingWorld
        ] = {}  # a few recent frames (views render in threads)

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
        rays = column_rays(origin, yaw, fx, fy, cx, cy, height, width, self.device)
        vis = level_visibility(world, rays, self._split_k)
        return shade(
            world, vis, lighting, 0.5 * (fx + fy), self.atlas, self.mat_inv_texel, self.sun
        )

