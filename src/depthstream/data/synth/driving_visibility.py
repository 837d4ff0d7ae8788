"""Visibility for the driving scene: the nearest surface per pixel of a *level* camera.

A level camera (rotation about ``y`` only) makes every image column a vertical plane of
rays sharing one horizontal direction ``(h_x, h_z)``. Per column each footprint (box
rectangle, cylinder or ellipsoid circle) is intersected once with that 2-D ray, giving an
interval ``[t_in, t_out]`` and the rows it can cover (:func:`row_ranges`); the at most
``K`` extrusions a column can show form its candidate table (:func:`candidates`). Per row
tile only the vertical slab test of those candidates remains (:func:`extrusion_hits`); the
ellipsoids get the exact quadric test in their rows (:func:`ellipsoid_hits`), and the
ground plane ``y = 0`` closes the rows below the horizon. Ray parameters are camera
z-depths, because the ray direction is ``R K⁻¹ (u, v, 1)``.

Minima carry their argument in the low mantissa bits (:func:`argmin_slot`), and the rest is
float arithmetic too: on CPU, comparisons, ``where`` and gathers cost an order of magnitude
more than arithmetic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from depthstream.data.synth.driving_layout import DrivingWorld

MISS = 1e30  # ray parameter of "no hit" inside the renderer (anything >= MISS_TEST)
MISS_TEST = 1e20
ROW_TILE = 48  # rows per tile of the extrusion slab test (before splitting)


@dataclass
class ColumnRays:
    """The rays of a level camera, per row and per column.

    ``yn`` ``(H,)`` normalised image y (``(v - c_y) / f_y``, the horizon row nudged to
    ``-1e-7`` so that it counts as above), ``yinv`` ``(H,)`` its inverse, ``hx``, ``hz``
    ``(W,)`` the horizontal world direction of each column (unnormalised, ``z``-component
    of the camera ray 1), ``forward`` whether every column looks along ``+z``.
    """

    origin: list[float]
    yn: Tensor
    yinv: Tensor
    hx: Tensor
    hz: Tensor
    forward: bool
    fy: float
    cy: float
    H: int
    W: int

    @property
    def horizon(self) -> int:
        """First row below the horizon (rows ``>= horizon`` look down), clamped to ``[0, H]``."""
        return int(min(max(math.floor(self.cy) + 1, 0), self.H))


@dataclass
class Extrusions:
    """Column footprints of the extrusions (boxes, then vertical cylinders) in front of the
    camera; every tensor is ``(W, N)`` except the per-primitive ``(N,)`` ones.

    ``t_in``/``t_out`` the column ray's interval inside the footprint, ``nx``/``nz`` the
    entry face's normal, ``s`` the texture coordinate along the face, ``A``/``B`` ``(N,)``
    the vertical extent relative to the camera, ``top`` ``(N,)`` the top ``y``, ``gid``
    ``(N,)`` the global primitive id, ``v_lo``/``v_hi``/``ok`` the rows each can cover.
    """

    t_in: Tensor
    t_out: Tensor
    nx: Tensor
    nz: Tensor
    s: Tensor
    A: Tensor
    B: Tensor
    top: Tensor
    gid: Tensor
    v_lo: Tensor
    v_hi: Tensor
    ok: Tensor


def column_rays(
    origin: list[float],
    yaw: float,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    H: int,
    W: int,
    device: torch.device,
) -> ColumnRays:
    """The row and column directions of a level camera at ``origin`` with heading ``yaw``."""
    xn = (torch.arange(W, device=device, dtype=torch.float32) - cx) / fx
    yn = (torch.arange(H, device=device, dtype=torch.float32) - cy) / fy
    yn = torch.where(yn == 0, torch.full_like(yn, -1e-7), yn)  # the horizon row counts as above
    c, s = math.cos(yaw), math.sin(yaw)
    hx, hz = xn * c + s, c - xn * s  # horizontal ray direction per column (W,)
    forward = bool((hz > 0).all())  # then nothing behind the camera plane can be hit
    return ColumnRays(origin, yn, 1.0 / yn, hx, hz, forward, fy, cy, H, W)


def _safe_inv(h: Tensor) -> Tensor:
    """``1 / h`` with ``|h| < 1e-12`` replaced by ``1e-12``."""
    return 1.0 / torch.where(h.abs() < 1e-12, torch.full_like(h, 1e-12), h)


def _box_footprints(world: DrivingWorld, rays: ColumnRays, bi: Tensor) -> tuple[Tensor, ...]:
    """Column rays against the rectangles of boxes ``bi``: ``(t_in, t_out, n_x, n_z, s)``,
    each ``(W, Nb)``; ``s`` runs along the entry face from the box's texture origin."""
    ox, _, oz = rays.origin
    hx, hz = rays.hx, rays.hz
    ihx, ihz = _safe_inv(hx)[:, None], _safe_inv(hz)[:, None]
    b, battr = world.boxes[bi], world.attr[bi]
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
    return b_in, b_out, b_nx, b_nz, s_z + xface * (s_x - s_z)


def extrusion_footprints(world: DrivingWorld, rays: ColumnRays) -> Extrusions:
    """Footprint intervals, entry normals, texture coordinate and coverable rows of every box
    and cylinder that can be in front of the camera, per column."""
    ox, oy, oz = rays.origin
    dev = rays.yn.device
    b, cyl = world.boxes, world.cyls
    forward = rays.forward
    bi = (b[:, 5] > oz).nonzero().squeeze(1) if forward else torch.arange(len(b), device=dev)
    ci = (
        (cyl[:, 1] + cyl[:, 2] > oz).nonzero().squeeze(1)
        if forward
        else torch.arange(len(cyl), device=dev)
    )
    b_in, b_out, b_nx, b_nz, b_s = _box_footprints(world, rays, bi)
    b, cyl = b[bi], cyl[ci]
    c_in, c_out, c_nx, c_nz = circles(cyl[:, 0], cyl[:, 1], cyl[:, 2], ox, oz, rays.hx, rays.hz)
    cattr = world.attr[len(world.boxes) + ci]
    c_s = (torch.atan2(c_nz, c_nx) / (2 * math.pi) + 0.5) * cattr[:, 9]
    e_in = torch.cat([b_in, c_in], 1)
    e_out = torch.cat([b_out, c_out], 1)
    e_top = torch.cat([b[:, 2], cyl[:, 3]])
    A, B = e_top - oy, torch.cat([b[:, 3], cyl[:, 4]]) - oy
    e_gid = torch.cat([bi, len(world.boxes) + ci]).float()
    v_lo, v_hi, e_ok = row_ranges(e_in, e_out, A, B, rays.fy, rays.cy, rays.H)
    nx, nz, s = torch.cat([b_nx, c_nx], 1), torch.cat([b_nz, c_nz], 1), torch.cat([b_s, c_s], 1)
    return Extrusions(e_in, e_out, nx, nz, s, A, B, e_top, e_gid, v_lo, v_hi, e_ok)


def candidate_table(
    ext: Extrusions, H: int, W: int
) -> tuple[tuple[Tensor, Tensor, Tensor] | None, Tensor]:
    """Per column the extrusions whose rows are visible in it.

    Returns:
        ``(slab, v_lo, v_hi)`` or None when no column has a candidate: ``slab`` ``(4, K, W)``
        per candidate ``A, B, t_in, t_out``, ``v_lo``/``v_hi`` ``(K, W)`` its first and
        last row (padding: first row ``H + 1``); and ``table`` ``(6, W * K)`` (``(6, W)``
        zeros without candidates), rows ``t_in, n_x, n_z, s, top y, global id``.
    """
    cand = candidates(ext.ok, None)
    if cand is None:
        return None, torch.zeros(6, W, device=ext.ok.device)
    sel, idx = cand  # (W, K)
    g = lambda x: x.gather(1, idx)  # noqa: E731
    c_tin = g(ext.t_in).masked_fill(~sel, float("inf")).clamp(min=0.0) + 0.0  # no -0.0 (bit trick)
    c_tout, c_vlo, c_vhi = g(ext.t_out), g(ext.v_lo).masked_fill(~sel, H + 1.0), g(ext.v_hi)
    c_A, c_B = ext.A[idx], ext.B[idx]
    slab = torch.stack([c_A, c_B, c_tin, c_tout]).transpose(1, 2).contiguous()
    vlo_t, vhi_t = c_vlo.T.contiguous(), c_vhi.T.contiguous()
    table = torch.stack(
        [c_tin, g(ext.nx), g(ext.nz), g(ext.s), ext.top[idx], ext.gid[idx]]
    ).reshape(6, -1)
    return (slab, vlo_t, vhi_t), table


def _row_tiles(horizon: int, H: int) -> list[tuple[int, int]]:
    """Row tiles of :data:`ROW_TILE` rows that never straddle the horizon, as a stack
    (the top tile last, so it is popped first)."""
    stack = [(r, min(r + ROW_TILE, horizon)) for r in range(0, horizon, ROW_TILE)]
    stack += [(r, min(r + ROW_TILE, H)) for r in range(horizon, H, ROW_TILE)]
    stack.reverse()
    return stack


def extrusion_hits(
    cand: tuple[Tensor, Tensor, Tensor], rays: ColumnRays, split_k: int
) -> tuple[Tensor, Tensor]:
    """Nearest extrusion per pixel by the vertical slab test of each row tile's candidates.

    A tile with more than ``split_k`` candidates (near the horizon, where far objects pile
    up) is halved while it has at least 8 rows.

    Returns:
        ``t`` ``(H, W)`` z-depth (``MISS`` where none is hit) and ``k`` ``(H, W)`` int32
        the winner's slot in its column's candidate table.
    """
    slab, vlo_t, vhi_t = cand
    H, W, dev = rays.H, rays.W, rays.yn.device
    t_ext = torch.full((H, W), MISS, device=dev)
    k_ext = torch.zeros((H, W), dtype=torch.int32, device=dev)
    horizon = rays.horizon
    stack = _row_tiles(horizon, H)
    while stack:
        r0, r1 = stack.pop()
        m = (vlo_t < r1) & (vhi_t >= r0)  # (K, W): candidates with rows in the tile
        k = int(m.sum(dim=0).max())
        if k == 0:
            continue
        if k > split_k and r1 - r0 >= 8:
            mid = (r0 + r1) // 2
            stack += [(mid, r1), (r0, mid)]
            continue
        kidx = torch.topk(m.to(torch.float32), k, dim=0, sorted=False)[1]  # (Kt, W)
        sub = slab.gather(1, kidx.unsqueeze(0).expand(4, -1, -1)).unsqueeze(2)  # (4, Kt, 1, W)
        near, farc = (sub[0], sub[1]) if r0 >= horizon else (sub[1], sub[0])
        yi = rays.yinv[r0:r1].view(1, -1, 1)
        enter = torch.maximum(near * yi, sub[2])
        leave = torch.minimum(farc * yi, sub[3])
        th = torch.maximum(enter, (enter - leave) * 1e30)  # empty slab interval: a miss
        best, slot = argmin_slot(th)
        t_ext[r0:r1] = best
        k_ext[r0:r1] = kidx.gather(0, slot)
    return t_ext, k_ext


def _quadric_hits(e: Tensor, sel: Tensor, rays: ColumnRays, r0: int, r1: int) -> Tensor:
    """Exact ray-ellipsoid test of the candidates ``e`` ``(W, K, 5)`` (``sel`` false on
    padding) in rows ``[r0, r1)``: ``(K, R, W)`` z-depth, huge where a ray misses."""
    ox, oy, oz = rays.origin
    hx, hz = rays.hx, rays.hz
    # in coordinates scaled to the unit sphere: q = (o - c) / r, d = (hx, yn, hz) / r
    irh, irv = 1.0 / e[..., 3], 1.0 / e[..., 4]
    qx = ((ox - e[..., 0]) * irh).masked_fill(~sel, 1e3)  # padding: far away, a miss
    qy, qz = (oy - e[..., 1]) * irv, (oz - e[..., 2]) * irh
    dx, dz = hx[:, None] * irh, hz[:, None] * irh
    la, lb = dx * dx + dz * dz, dx * qx + dz * qz
    T = lambda x: x.T.contiguous().unsqueeze(1)  # noqa: E731  (W, K) -> (K, 1, W)
    dy = rays.yn[r0:r1].view(1, -1, 1) * T(irv)  # (K, R, W)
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
    return torch.maximum(th, (1e-4 - th) * 1e30)  # behind the camera: a miss


def ellipsoid_hits(world: DrivingWorld, rays: ColumnRays) -> tuple[Tensor, Tensor, tuple[int, int]]:
    """Nearest ellipsoid (tree crown) per pixel: bounding cylinders give each column's
    candidates and rows, then the exact quadric test.

    Returns:
        ``t`` ``(H, W)`` z-depth (``MISS`` where none is hit), ``gid`` ``(H, W)`` float
        global primitive id of the winner, and the rows ``(r0, r1)`` that were tested.
    """
    ox, oy, oz = rays.origin
    H, W, dev = rays.H, rays.W, rays.yn.device
    ell = world.ells
    li = (
        (ell[:, 2] + ell[:, 3] > oz).nonzero().squeeze(1)
        if rays.forward
        else torch.arange(len(ell), device=dev)
    )
    ell = ell[li]
    l_in, l_out, _, _ = circles(ell[:, 0], ell[:, 2], ell[:, 3], ox, oz, rays.hx, rays.hz)
    lv_lo, lv_hi, l_ok = row_ranges(
        l_in, l_out, ell[:, 1] - ell[:, 4] - oy, ell[:, 1] + ell[:, 4] - oy, rays.fy, rays.cy, H
    )
    t_ell = torch.full((H, W), MISS, device=dev)
    g_ell = torch.zeros((H, W), device=dev)
    ell_rows = (0, 0)
    lcand = candidates(l_ok, None)
    if lcand is not None:
        lsel, lidx = lcand
        rows = lv_lo[l_ok].min(), lv_hi[l_ok].max()
        r0, r1 = int(rows[0].clamp(min=0)), int(rows[1].clamp(max=H - 1)) + 1
        ell_rows = (r0, r1)
        th = _quadric_hits(ell[lidx], lsel, rays, r0, r1)
        best, slot = argmin_slot(th)
        t_ell[r0:r1] = best
        g_ell[r0:r1] = (len(world.boxes) + len(world.cyls) + li[lidx]).float().T.gather(0, slot)
    return t_ell, g_ell, ell_rows


def ground_hits(world: DrivingWorld, rays: ColumnRays) -> Tensor:
    """``(H, W)`` z-depth of the ground plane ``y = 0`` (rows below the horizon, inside the
    window ``z <= z_hi``), huge elsewhere."""
    _, oy, oz = rays.origin
    yn = rays.yn
    tg_row = torch.where(yn > 0, -oy * rays.yinv, torch.full_like(yn, MISS))
    zg = oz + tg_row[:, None] * rays.hz[None, :]
    return torch.maximum(tg_row[:, None], (zg - world.z_hi) * 1e30)


def level_visibility(world: DrivingWorld, rays: ColumnRays, split_k: int) -> dict:
    """Nearest hit per pixel of a level camera: ``t_hit`` (z-depth, 0 where nothing is hit)
    and which surface it is.

    Returns:
        dict of ``(H, W)`` tensors ``t_hit``, ``hit`` (bool), the kinds as 0/1 floats
        ``fhit``, ``fext`` (extrusion; extrusions win ties), ``fside`` (an extrusion's side,
        where ``t`` equals its ``t_in``), ``fell`` (ellipsoid), ``fground``; ``gid``
        int32 global primitive id (the ground row where nothing is hit), ``col`` ``(6, H,
        W)`` the winner's row of the candidate table; and ``horizon``, ``ell_rows``, the
        rays' ``yn``, ``hx``, ``hz`` and ``origin``.
    """
    H, W, dev = rays.H, rays.W, rays.yn.device
    cand, table = candidate_table(extrusion_footprints(world, rays), H, W)
    t_ell, g_ell, ell_rows = ellipsoid_hits(world, rays)
    if cand is not None:
        t_ext, k_ext = extrusion_hits(cand, rays, split_k)
    else:
        t_ext = torch.full((H, W), MISS, device=dev)
        k_ext = torch.zeros((H, W), dtype=torch.int32, device=dev)
    t = torch.minimum(torch.minimum(t_ext, t_ell), ground_hits(world, rays))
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
        "horizon": rays.horizon,
        "ell_rows": ell_rows,
        "yn": rays.yn,
        "hx": rays.hx,
        "hz": rays.hz,
        "origin": rays.origin,
    }


def argmin_slot(values: Tensor) -> tuple[Tensor, Tensor]:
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


def circles(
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


def row_ranges(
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


def candidates(ok: Tensor, valid: Tensor | None) -> tuple[Tensor, Tensor] | None:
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
