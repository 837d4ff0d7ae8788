"""Shading for the driving scene: the colour of the surfaces :mod:`.driving_visibility` found.

Textures are looked up with world-space coordinates (relative to each car for cars, so
they move with it), mip-mapped by the pixel footprint; facades get box-filtered windows and
the road its lane markings. Shading is view-independent (Lambertian sun plus hemispherical
ambient, a little distance haze), so stereo pairs and consecutive frames agree up to
occlusions, moving objects and resampling; sky where nothing is hit. Dense float
arithmetic over the pixels (kinds as 0/1 float masks), restricted to the rows where a term
can be non-zero (lane markings below the horizon, ellipsoid normals within the crowns'
rows, sky above the lowest sky pixel).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from depthstream.data.synth.driving_layout import MATERIALS, ROAD_HALF_WIDTH, DrivingWorld
from depthstream.data.synth.textures import TextureAtlas, filtered_box, filtered_pulse_train

_GLASS = torch.tensor([0.13, 0.15, 0.19])
_MARKING = torch.tensor([0.88, 0.88, 0.85])
_HAZE = torch.tensor([0.86, 0.89, 0.93])
_ZENITH = torch.tensor([0.38, 0.56, 0.85])


@dataclass
class Surface:
    """The visible surface per pixel, every tensor ``(H, W)`` unless noted.

    ``px, py, pz`` the world hit point, ``inv_dnorm`` ``1 / |ray|`` (the ray's z is 1),
    ``dist`` the distance to the hit, ``footprint`` metres per pixel across the ray,
    ``attr`` ``(11, H, W)`` the hit primitive's attribute row, ``nx, ny, nz`` the normal,
    ``tu, tv`` texture coordinates in metres, ``fflat`` 1 on the ground and extrusion tops.
    """

    px: Tensor
    py: Tensor
    pz: Tensor
    inv_dnorm: Tensor
    dist: Tensor
    footprint: Tensor
    attr: Tensor
    nx: Tensor
    ny: Tensor
    nz: Tensor
    tu: Tensor
    tv: Tensor
    fflat: Tensor


def surface(world: DrivingWorld, vis: dict, focal: float) -> Surface:
    """Hit points, normals and texture coordinates: up and world ``(x, z)`` on the ground and
    tops, tabulated per column on sides (``s`` along the face, ``y``), the gradient and
    triplanar coordinates on ellipsoids (:func:`_ellipsoid_frames`)."""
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
    attr = world.attr_t.index_select(1, vis["gid"].reshape(-1)).view(-1, H, W)  # (11, H, W)
    col = vis["col"]  # (6, H, W)
    ux, uz = px - attr[5], pz - attr[7]
    nx, nz = fside * col[1], fside * col[2]
    ny = -fflat
    tu = torch.lerp(ux, col[3], fside)
    tv = torch.lerp(uz, py, fside)
    s = Surface(px, py, pz, inv_dnorm, dist, footprint, attr, nx, ny, nz, tu, tv, fflat)
    _ellipsoid_frames(world, vis, s, ux, uz)
    return s


def _ellipsoid_frames(world: DrivingWorld, vis: dict, s: Surface, ux: Tensor, uz: Tensor) -> None:
    """In place on ``s``, within the crowns' rows: add the ellipsoid's unit gradient to the
    normal and blend in triplanar texture coordinates (the plane facing the normal)."""
    e0, e1 = vis["ell_rows"]
    if e1 <= e0:
        return
    W = ux.shape[1]
    fell, px, py, pz = vis["fell"], s.px, s.py, s.pz
    a = world.quad_t.index_select(1, vis["gid"][e0:e1].reshape(-1)).view(5, e1 - e0, W)
    gx = (px[e0:e1] - a[0]) * a[3]
    gy = (py[e0:e1] - a[1]) * a[4]
    gz = (pz[e0:e1] - a[2]) * a[3]
    gn = torch.rsqrt(gx * gx + gy * gy + gz * gz + 1e-20) * fell[e0:e1]
    gx, gy, gz = gx * gn, gy * gn, gz * gn
    s.nx[e0:e1] += gx
    s.ny[e0:e1] += gy
    s.nz[e0:e1] += gz
    ax_, ay_, az_ = gx.abs(), gy.abs(), gz.abs()
    eu = torch.where(ax_ >= torch.maximum(ay_, az_), uz[e0:e1], ux[e0:e1])
    ev = torch.where(ay_ >= torch.maximum(ax_, az_), uz[e0:e1], py[e0:e1] - s.attr[6, e0:e1])
    fe = fell[e0:e1]
    s.tu[e0:e1] = torch.lerp(s.tu[e0:e1], eu, fe)
    s.tv[e0:e1] = torch.lerp(s.tv[e0:e1], ev, fe)


def textured_albedo(
    s: Surface, vis: dict, atlas: TextureAtlas, mat_inv_texel: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Textured albedo of each pixel's material (side or top material; the ground row's is
    grass, asphalt on the road), the mip level from the footprint and the incidence.

    Returns:
        ``albedo`` ``(3, H, W)``, ``froad`` ``(H, W)`` 1 on visible road, and ``cos_i``
        ``(H, W)`` the cosine of incidence (at least 0.03).
    """
    H, W = s.px.shape
    hx, hz, yn = vis["hx"].view(1, W), vis["hz"].view(1, W), vis["yn"].view(H, 1)
    hr = vis["horizon"]
    froad = torch.zeros_like(vis["t_hit"])
    froad[hr:] = (s.px[hr:].abs() < ROAD_HALF_WIDTH).float() * vis["fground"][hr:]
    mat = torch.lerp(s.attr[0], s.attr[1], s.fflat) + froad * float(
        MATERIALS["asphalt"] - MATERIALS["grass"]
    )
    mat_i = mat.round().to(torch.int32).reshape(-1)
    cos_i = ((s.nx * hx + s.ny * yn + s.nz * hz) * -s.inv_dnorm).clamp_(min=0.03)  # incidence
    inv_texel = mat_inv_texel.index_select(0, mat_i).view(H, W)
    lod = torch.log2(s.footprint * inv_texel * torch.rsqrt(cos_i) + 1e-12)
    colour = atlas.sample(
        mat_i,
        (s.tu * inv_texel).reshape(-1),
        (s.tv * inv_texel).reshape(-1),
        lod.reshape(-1),
        channels_first=True,
    )
    return colour.view(3, H, W) * s.attr[2:5], froad, cos_i


def paint_windows(albedo: Tensor, s: Surface, vis: dict, fp_wall: Tensor, oy: float) -> None:
    """In place: glass windows on facades (box-filtered, so they do not alias), above 2.6 m
    and below the roof. A camera below 2.6 m sees those heights only above its horizon
    (below it every hit has ``y >= oy > -2.6``), so only those rows are evaluated then."""
    H = albedo.shape[1]
    wr = vis["horizon"] if oy > -2.6 else H  # rows that can show a window
    if wr <= 0:
        return
    w_py, w_col = s.py[:wr], vis["col"][:, :wr]
    win = filtered_pulse_train(w_col[3] * (1 / 3.0), 0.22, 0.78, fp_wall[:wr] * (1 / 3.0))
    win = win * filtered_pulse_train(w_py * (-1 / 3.2), 0.3, 0.78, s.footprint[:wr] * (1 / 3.2))
    storeys = (
        (-2.6 - w_py).clamp(0.0, 1e-3) * (w_py - w_col[4] - 0.8).clamp(0.0, 1e-3)
    ) * 1e6  # 1 inside, else 0
    win = win * (vis["fside"][:wr] * s.attr[8, :wr] * storeys)
    albedo[:, :wr] = torch.lerp(albedo[:, :wr], _GLASS.to(albedo.device).view(3, 1, 1), win)


def paint_lane_markings(
    albedo: Tensor, s: Surface, hr: int, froad: Tensor, fp_wall: Tensor
) -> None:
    """In place, below the horizon row ``hr``: the dashed centre line (3 m in 9 m) and the
    solid edge lines, box-filtered over the footprint."""
    if hr >= albedo.shape[1]:
        return
    gx_, fp = s.px[hr:], s.footprint[hr:]
    centre = filtered_box(gx_, -0.075, 0.075, fp) * filtered_pulse_train(
        s.pz[hr:] * (1 / 9.0), 0.0, 1.0 / 3.0, fp_wall[hr:] * (1 / 9.0)
    )
    edge = filtered_box(gx_.abs(), ROAD_HALF_WIDTH - 0.37, ROAD_HALF_WIDTH - 0.25, fp)
    mark = torch.maximum(centre, edge).mul_(froad[hr:] * 0.9)
    albedo[:, hr:] = torch.lerp(albedo[:, hr:], _MARKING.to(albedo.device).view(3, 1, 1), mark)


def sun_and_haze(albedo: Tensor, s: Surface, sun: Tensor) -> Tensor:
    """``(3, H, W)`` lit colour: Lambertian sun (0.75) plus hemispherical ambient (0.42, less
    on down-facing normals), blended to the haze colour with distance (700 m e-folding)."""
    light = (
        (s.nx * sun[0] + s.ny * sun[1] + s.nz * sun[2])
        .clamp_(min=0.0)
        .mul_(0.75)
        .add_(s.ny, alpha=-0.18)
        .add_(0.42)
    )
    haze = _HAZE.to(albedo.device).view(3, 1, 1)
    return torch.lerp(albedo * light, haze, 1.0 - torch.exp(s.dist * (-1.0 / 700.0)))


def paint_sky(colour: Tensor, s: Surface, vis: dict) -> None:
    """In place: a haze-to-zenith gradient with the ray's elevation where nothing is hit
    (rows down to the lowest one with sky)."""
    H = colour.shape[1]
    dev = colour.device
    yn = vis["yn"].view(H, 1)
    missed = (~vis["hit"]).any(dim=1)  # (H,) rows with sky
    sky_rows = int(missed.nonzero().max()) + 1 if bool(missed.any()) else 0
    if sky_rows:
        elev = (-yn[:sky_rows] * s.inv_dnorm[:sky_rows]).clamp(min=1e-6, max=1.0)
        w_sky = torch.exp(0.6 * torch.log(elev))
        sky = torch.lerp(_HAZE.to(dev).view(3, 1, 1), _ZENITH.to(dev).view(3, 1, 1), w_sky)
        colour[:, :sky_rows] = torch.lerp(sky, colour[:, :sky_rows], vis["fhit"][:sky_rows])


def shade(
    world: DrivingWorld,
    vis: dict,
    lighting: bool,
    focal: float,
    atlas: TextureAtlas,
    mat_inv_texel: Tensor,
    sun: Tensor,
) -> dict[str, Tensor]:
    """Shade the visible surfaces of :func:`~.driving_visibility.level_visibility`'s ``vis``:
    texture, windows and lane markings, sun + ambient + haze (``lighting``; else the
    albedo); sky elsewhere.

    Returns:
        dict with ``rgb`` ``(H, W, 3)`` float in ``[0, 1]`` (a view: convert it first),
        ``depth`` ``(H, W)`` z-depth (0 = sky) and ``moving`` ``(H, W)`` bool.
    """
    s = surface(world, vis, focal)
    colour, froad, cos_i = textured_albedo(s, vis, atlas, mat_inv_texel)
    fp_wall = s.footprint / cos_i
    paint_windows(colour, s, vis, fp_wall, vis["origin"][1])
    paint_lane_markings(colour, s, vis["horizon"], froad, fp_wall)
    if lighting:
        colour = sun_and_haze(colour, s, sun)
    paint_sky(colour, s, vis)
    rgb = colour.clamp_(0.0, 1.0).permute(1, 2, 0)  # a view: callers convert (to uint8) first
    moving = (s.attr[10] * vis["fhit"]) > 0
    return {"rgb": rgb, "depth": vis["t_hit"], "moving": moving}
