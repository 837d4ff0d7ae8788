"""The driving scene's geometry: street dimensions, materials and the seeded layout.

Every builder appends primitives (numpy, float64) to a :class:`_PrimSet`, drawing from its
own random stream front to back along the street (``z`` from ``z_min`` to ``z_max``), so a
longer drive only appends to a shorter one's layout. The moving cars and the camera
trajectory are the scene's motion: functions of the frame index. World frame and units as in
:mod:`depthstream.data.synth.driving`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from torch import Tensor

from depthstream.data.synth.textures import (
    noise_texture,
    photo_texture,
    stripe_texture,
    tile_texture,
    with_contrast,
)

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


def _driving_textures(
    rng: np.random.Generator, lowfreq: float = 0.0, lowfreq_seed: tuple[int, int] = (0, 13)
) -> list[np.ndarray]:
    """One ``(S, S, 3)`` albedo texture (``S = TEXTURE_SIZE``) per material of :data:`MATERIALS`,
    in its order. ``lowfreq > 0`` multiplies each by ``1 + lowfreq · n`` with ``n`` a unit
    1/f^3.5 noise (features of a quarter to a whole tile, 1-8 m: what survives the mip maps
    at low resolutions) drawn from ``default_rng(lowfreq_seed)``, so ``rng``'s draws and the
    default textures are unchanged."""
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
        "paint": noise_texture(s, rng, contrast=0.25),  # 0.03 left near cars flat: no photometric signal
        "glass": noise_texture(s, rng, contrast=0.05),
        "rubber": noise_texture(s, rng, contrast=0.05),
    }
    if lowfreq > 0:
        extra = np.random.default_rng(list(lowfreq_seed))
        tex = {k: t * noise_texture(s, extra, contrast=lowfreq, beta=3.5) for k, t in tex.items()}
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
    """One attribute row: side and top material ids, tint(3), texture origin(3), windows, circ."""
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


# ---------------------------------------------------------------------- motion
def trajectory(
    rng: np.random.Generator, num_frames: int, speed: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The camera's drive: ``(z, x, yaw)``, each ``(num_frames,)`` float64; a varying speed
    along the street (``speed`` ± 30 % m per frame, default about 1 m) and a smooth weave
    within the lane. ``speed`` is a frame-rate change: the same drive sampled ``1 / speed``
    times as often per metre (the speed's period in frames scales with it; the weave is a
    function of ``z``), so ``speed=1`` is the default drive bit for bit."""
    f = np.arange(num_frames + 1) * float(speed)
    period = rng.uniform(30.0, 80.0)
    step = speed * (1.0 + 0.3 * np.sin(2 * np.pi * f / period + rng.uniform(0, 2 * np.pi)))
    z = np.concatenate([[0.0], np.cumsum(step[:-1])])[:num_frames]
    a1, l1, p1 = rng.uniform(0.25, 0.45), rng.uniform(40.0, 70.0), rng.uniform(0, 2 * np.pi)
    a2, l2, p2 = rng.uniform(0.05, 0.12), rng.uniform(20.0, 35.0), rng.uniform(0, 2 * np.pi)
    x = LANE_X + a1 * np.sin(2 * np.pi * z / l1 + p1) + a2 * np.sin(2 * np.pi * z / l2 + p2)
    dxdz = a1 * 2 * np.pi / l1 * np.cos(2 * np.pi * z / l1 + p1) + a2 * 2 * np.pi / l2 * np.cos(
        2 * np.pi * z / l2 + p2
    )
    return z, x, np.arctan(dxdz)


# ---------------------------------------------------------------------- static layout
def buildings(
    ps: _PrimSet, rng: np.random.Generator, side: int, z_min: float, z_max: float
) -> None:
    """Facades along one ``side`` (-1 left, +1 right): blocks with gaps, some set back."""
    z = z_min
    while z < z_max:
        if rng.random() < 0.22:  # a gap, sometimes with a building further back
            gap = rng.uniform(4.0, 14.0)
            if rng.random() < 0.6:
                building(ps, rng, side, z + 0.5, z + gap - 0.5, rng.uniform(14.0, 24.0))
            z += gap
            continue
        length = rng.uniform(8.0, 26.0)
        building(ps, rng, side, z, z + length, rng.uniform(0.0, 3.0))
        z += length + (rng.uniform(0.2, 1.5) if rng.random() < 0.5 else 0.0)


def building(
    ps: _PrimSet,
    rng: np.random.Generator,
    side: int,
    z0: float,
    z1: float,
    setback: float,
) -> None:
    """One facade box spanning ``[z0, z1]``, ``setback`` metres behind the sidewalk."""
    inner = SIDEWALK_OUTER + setback
    depth = rng.uniform(8.0, 16.0)
    height = rng.uniform(6.0, 22.0)
    x0, x1 = sorted((side * inner, side * (inner + depth)))
    mat = "brick" if rng.random() < 0.45 else "plaster"
    tint = np.array(_FACADE_TINTS[rng.integers(len(_FACADE_TINTS))]) * rng.uniform(0.85, 1.08)
    uvo = rng.uniform(0.0, 3.0, size=3)
    ps.boxes.append([x0, x1, -height, 0.0, z0, z1])
    ps.box_attr.append(_attr(mat, "concrete", tint, uvo, windows=True))


def sidewalks(ps: _PrimSet, z_min: float, z_max: float) -> None:
    """The two raised sidewalks between the road edge and :data:`SIDEWALK_OUTER`."""
    for side in (-1, 1):
        x0, x1 = sorted((side * ROAD_HALF_WIDTH, side * SIDEWALK_OUTER))
        ps.boxes.append([x0, x1, -SIDEWALK_HEIGHT, 0.0, z_min, z_max])
        ps.box_attr.append(_attr("concrete", "paving", (1.0, 1.0, 1.0)))


def poles(ps: _PrimSet, rng: np.random.Generator, side: int, z_min: float, z_max: float) -> None:
    """Metal poles (vertical cylinders) standing on one sidewalk."""
    tile_metal = TEXTURE_SIZE * _MATERIALS["metal"][1]
    z = z_min + rng.uniform(0.0, 20.0)
    while z < z_max:
        r, h = rng.uniform(0.07, 0.12), rng.uniform(4.0, 8.0)
        ps.cyls.append([side * rng.uniform(5.75, 6.0), z, r, -h, -SIDEWALK_HEIGHT])
        circ = max(1, round(2 * np.pi * r / tile_metal)) * tile_metal
        ps.cyl_attr.append(_attr("metal", "metal", np.full(3, rng.uniform(0.8, 1.1)), circ=circ))
        z += rng.uniform(15.0, 35.0)


def trees(ps: _PrimSet, rng: np.random.Generator, side: int, z_min: float, z_max: float) -> None:
    """Trees on one sidewalk: a cylinder trunk and an ellipsoid crown each."""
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


def car_boxes(rng: np.random.Generator) -> tuple[list, list]:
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


def parked_cars(
    ps: _PrimSet, rng: np.random.Generator, side: int, z_min: float, z_max: float
) -> None:
    """Cars parked along one kerb (static; their texture origin is the car's centre)."""
    z = z_min
    while z < z_max:
        z += rng.uniform(0.8, 3.0) if rng.random() < 0.7 else rng.uniform(6.0, 20.0)
        boxes, attrs = car_boxes(rng)
        half = boxes[1][5]
        cx, cz = side * (ROAD_HALF_WIDTH - 1.05) + rng.uniform(-0.1, 0.1), z + half
        for b, a in zip(boxes, attrs):
            ps.boxes.append([b[0] + cx, b[1] + cx, b[2], b[3], b[4] + cz, b[5] + cz])
            a = list(a)
            a[5:8] = [cx, 0.0, cz]
            ps.box_attr.append(a)
        z = cz + half


def moving_cars(
    rng_oncoming: np.random.Generator,
    rng_ahead: np.random.Generator,
    z_min: float,
    z_max: float,
    num_frames: int,
    speed: float = 1.0,
) -> list[tuple]:
    """Cars as ``(x, z0, v, boxes, attrs)`` with centre ``z0 + v·frame``: oncoming and ahead
    in the ego lane (boxes and attributes in the car's frame, :func:`car_boxes`); their
    speeds in m per frame are scaled by the drive's ``speed`` (:func:`trajectory`)."""
    cars = []
    z = z_min
    while z < z_max + 1.6 * speed * num_frames:  # oncoming lane, v < 0: from far ahead
        z += rng_oncoming.uniform(15.0, 60.0)
        cars.append(
            (
                -LANE_X + rng_oncoming.uniform(-0.2, 0.2),
                z,
                -rng_oncoming.uniform(0.8, 1.6) * speed,
                *car_boxes(rng_oncoming),
            )
        )
    z = rng_ahead.uniform(12.0, 30.0)  # ahead of the camera, at least as fast as it ever drives
    while z < z_max:
        cars.append(
            (
                LANE_X + rng_ahead.uniform(-0.15, 0.15),
                z,
                rng_ahead.uniform(1.35, 1.6) * speed,
                *car_boxes(rng_ahead),
            )
        )
        z += rng_ahead.uniform(25.0, 80.0)
    return cars


def static_layout(streams: list[np.random.Generator], z_min: float, z_max: float) -> _PrimSet:
    """Every static primitive of the street over ``[z_min, z_max]``: per side (left, then
    right) buildings, poles, trees and parked cars from ``streams[1:9]`` (one stream per kind
    and side), then the sidewalks."""
    static = _PrimSet.empty()
    for k, side in enumerate((-1, 1)):
        buildings(static, streams[1 + k], side, z_min, z_max)
        poles(static, streams[3 + k], side, z_min, z_max)
        trees(static, streams[5 + k], side, z_min, z_max)
        parked_cars(static, streams[7 + k], side, z_min, z_max)
    sidewalks(static, z_min, z_max)
    return static
