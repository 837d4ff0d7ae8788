"""The ``endoscopy`` scene: a camera with a co-located light moving through a curved,
folded tube of tissue. Millimetres.

Geometry: an implicit surface. With the tube axis along world ``z`` and a centreline
``c(z) = (a_x sin(k_x z + φ_x), a_y sin(k_y z + φ_y))``, a point ``p`` at radius
``ρ = |p_xy - c(z)|`` and angle ``θ`` around the centreline is inside the cavity when

    ``f(p) = ρ - R(z, θ) < 0``,   ``R = R₀(z) - fold(z) (1 + 0.3 cos(θ - θ_f)) + Σ_m b_m cos(mθ + φ_m + κ_m z)``

with a slowly varying base radius ``R₀`` (10–25 mm overall), sharp periodic ring folds
(``fold = a_f (½ + ½ cos(k_f z + φ_f))^6``, like haustral folds) and low-order angular
bumps. The tube is capped at both ends. Rays are sphere-traced (Hart 1996) with steps
``max(-f / L, s_min)``, where ``L`` is an analytic bound on ``|∇f|`` computed from these
parameters (valid away from the axis, ``ρ ≥ 0.75 R_min``, where the surface is) and
``s_min`` a small floor so grazing rays converge; a step that lands in the tissue is
refined by bisection. Hand-written: no library ray-marches implicit surfaces in PyTorch.

Appearance: tissue albedo from the ``skimage.data.retina`` photograph (vessels) tinted
pink-red, modulated by a tinted ``immunohistochemistry`` photo and procedural noise,
mapped with surface coordinates ``(θ, z)`` so it is fixed on the tissue. Lighting: a
point light at the camera centre with inverse-square falloff (a surface brightens as the
camera approaches it), Lambertian diffuse plus Blinn-Phong specular (with the light at the
eye the half vector is the view direction: wet highlights where tissue faces the camera),
and ``cos⁴`` vignetting. ``lighting=False`` renders the albedo (photometrically
consistent across frames, for tests of the geometry).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from depthstream.data.formats.scared import SCARED_SIZE
from depthstream.data.synth.textures import (
    TextureAtlas,
    noise_texture,
    photo_texture,
    with_contrast,
)

#: SCARED-like intrinsics at ``(1024, 1280)``: fx = fy ≈ 1035 px, principal point at the centre.
SCARED_K = np.array([[1035.0, 0.0, 639.5], [0.0, 1035.0, 511.5], [0.0, 0.0, 1.0]])
TEXTURE_SIZE = 256
_FOLD_POWER = 6


def endoscopy_intrinsics(height: int, width: int) -> np.ndarray:
    """SCARED-like intrinsics scaled to ``(height, width)`` (``(3, 3)`` float64)."""
    from depthstream.geometry import scale_intrinsics

    K = torch.from_numpy(SCARED_K).unsqueeze(0)
    return scale_intrinsics(K, width / SCARED_SIZE[1], height / SCARED_SIZE[0])[0].numpy()


class EndoscopyScene:
    """A seeded tube-like cavity and an endoscope trajectory through it (module docstring).

    Args:
        seed: geometry, texture and trajectory seed.
        num_frames: number of frames of the trajectory.
        device: tensor device for rendering.
        rotation_scale: factor on the endoscope's wobble (the yaw, pitch and roll it adds to
            the direction along the tube); 1 (the default) is the original renderer, bit for
            bit; below 1 the camera turns less per frame (docs/endoscopy.md, issue 17).
    """

    name = "endoscopy"
    unit = "mm"
    baseline = None

    def __init__(
        self, seed: int, num_frames: int, device: str | torch.device = "cpu", rotation_scale: float = 1.0
    ) -> None:
        if not (math.isfinite(rotation_scale) and rotation_scale >= 0):
            raise ValueError(f"endoscopy rotation_scale must be a finite number >= 0, got {rotation_scale!r}.")
        self.seed = int(seed)
        self.rotation_scale = float(rotation_scale)
        self.num_frames = int(num_frames)
        self.device = torch.device(device)
        streams = [
            np.random.default_rng(s) for s in np.random.SeedSequence(self.seed + 7919).spawn(4)
        ]
        g = streams[0]
        self.p = {
            "ax": g.uniform(5.0, 10.0),
            "kx": 2 * np.pi / g.uniform(140.0, 260.0),
            "px": g.uniform(0, 2 * np.pi),
            "ay": g.uniform(5.0, 10.0),
            "ky": 2 * np.pi / g.uniform(140.0, 260.0),
            "py": g.uniform(0, 2 * np.pi),
            "rm": g.uniform(16.5, 18.5),
            "ra": g.uniform(2.5, 4.0),
            "kr": 2 * np.pi / g.uniform(60.0, 120.0),
            "pr": g.uniform(0, 2 * np.pi),
            "fa": g.uniform(1.8, 3.0),
            "fk": 2 * np.pi / g.uniform(22.0, 34.0),
            "fp": g.uniform(0, 2 * np.pi),
            "ft": g.uniform(0, 2 * np.pi),
            "b2": g.uniform(0.5, 1.0),
            "k2": 2 * np.pi / g.uniform(40.0, 80.0),
            "p2": g.uniform(0, 2 * np.pi),
            "b3": g.uniform(0.3, 0.7),
            "k3": 2 * np.pi / g.uniform(30.0, 60.0),
            "p3": g.uniform(0, 2 * np.pi),
        }
        self._trajectory(streams[1])
        self.z_begin = float(self._z_cam[0]) - 40.0
        self.z_end = float(self._z_cam[-1]) + 250.0
        self.lipschitz = self._lipschitz_bound()
        rng_tex = streams[2]
        s = TEXTURE_SIZE
        tissue = photo_texture("retina", s, crop=0.45)
        mottle = with_contrast(photo_texture("immunohistochemistry", s), 0.35)
        grey = mottle.mean(axis=2, keepdims=True)
        textures = [
            with_contrast(tissue, 1.3),
            np.repeat(grey, 3, axis=2) * noise_texture(s, rng_tex, contrast=0.15),
        ]
        self.atlas = TextureAtlas(textures, device=self.device)
        self.texel = 0.12  # mm per texel of the tissue texture along z
        circumference = 2 * np.pi * self.p["rm"]
        self.tiles_around = max(1, round(circumference / (s * self.texel)))
        self.colour = torch.tensor([0.80, 0.36, 0.30], device=self.device) * torch.tensor(
            streams[3].uniform(0.92, 1.08, 3), device=self.device, dtype=torch.float32
        )

    # ------------------------------------------------------------------ geometry
    def _trajectory(self, rng: np.random.Generator) -> None:
        n = self.num_frames
        f = np.arange(n)
        speed = 2.0 + 0.7 * np.sin(
            2 * np.pi * f / rng.uniform(20.0, 50.0) + rng.uniform(0, 2 * np.pi)
        )  # 1.3..2.7 mm
        z = np.concatenate([[0.0], np.cumsum(speed[:-1])])
        off_a, off_k, off_p = (
            rng.uniform(1.5, 3.0),
            2 * np.pi / rng.uniform(40.0, 90.0),
            rng.uniform(0, 2 * np.pi, 2),
        )
        offset = np.stack(
            [off_a * np.sin(off_k * z + off_p[0]), off_a * np.cos(0.8 * off_k * z + off_p[1])],
            axis=1,
        )
        wob = [
            (rng.uniform(0.12, 0.3), 2 * np.pi / rng.uniform(25.0, 60.0), rng.uniform(0, 2 * np.pi))
            for _ in range(3)
        ]
        yaw = wob[0][0] * np.sin(wob[0][1] * f + wob[0][2])
        pitch = wob[1][0] * np.sin(wob[1][1] * f + wob[1][2])
        roll = 2.0 * wob[2][0] * np.sin(wob[2][1] * f + wob[2][2])
        poses = []
        for i in range(n):
            centre = self._centre_np(z[i])
            pos = np.array([centre[0] + offset[i, 0], centre[1] + offset[i, 1], z[i]])
            ahead = self._centre_np(z[i] + 15.0)
            k = self.rotation_scale
            # the camera aims at the centreline 15 mm ahead from its (off-centre) position;
            # k < 1 aims from centre + k * offset (less turning as the offset swings)
            aim_from = pos if k == 1.0 else np.array([centre[0] + k * offset[i, 0], centre[1] + k * offset[i, 1], z[i]])
            fwd = np.array([ahead[0], ahead[1], z[i] + 15.0]) - aim_from
            fwd /= np.linalg.norm(fwd)
            R = _look_rotation(fwd) @ _euler_yxz(k * yaw[i], k * pitch[i], k * roll[i])
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, pos
            poses.append(T)
        self._z_cam = z
        self._poses = np.stack(poses)

    def centreline(self, z: Tensor) -> Tensor:
        """``(N, 2)`` world ``(x, y)`` of the tube's centreline at heights ``z`` ``(N,)``."""
        p = self.p
        return torch.stack(
            [
                p["ax"] * torch.sin(p["kx"] * z + p["px"]),
                p["ay"] * torch.sin(p["ky"] * z + p["py"]),
            ],
            dim=1,
        )

    def _centre_np(self, z: float) -> np.ndarray:
        p = self.p
        return np.array(
            [p["ax"] * np.sin(p["kx"] * z + p["px"]), p["ay"] * np.sin(p["ky"] * z + p["py"])]
        )

    def _lipschitz_bound(self) -> float:
        """Upper bound of ``|∇f|`` for ``ρ ≥ 0.75 R_min`` (see the module docstring)."""
        p = self.p
        q = np.linspace(0, 2 * np.pi, 4001)
        base = 0.5 + 0.5 * np.cos(q)
        fold_slope = (
            p["fa"]
            * 1.3
            * p["fk"]
            * np.max(_FOLD_POWER * base ** (_FOLD_POWER - 1) * 0.5 * np.abs(np.sin(q)))
        )
        r_z = p["ra"] * p["kr"] + fold_slope + p["b2"] * p["k2"] + p["b3"] * p["k3"]
        r_theta = 0.3 * p["fa"] + 2 * p["b2"] + 3 * p["b3"]
        r_min = p["rm"] - p["ra"] - 1.3 * p["fa"] - p["b2"] - p["b3"]
        c_slope = math.hypot(p["ax"] * p["kx"], p["ay"] * p["ky"])
        # ∇f = (ê_ρ - (R_θ/ρ) ê_θ, ∂f/∂z): |∇_xy f| = sqrt(1 + (R_θ/ρ)²) and
        # |∂f/∂z| ≤ |c'| sqrt(1 + (R_θ/ρ)²) + |R_z|, bounded for ρ ≥ 0.75 R_min
        inplane = math.sqrt(1.0 + (r_theta / (0.75 * r_min)) ** 2)
        return float(1.05 * math.hypot(inplane, c_slope * inplane + r_z))

    def sdf(self, points: Tensor) -> Tensor:
        """The implicit function ``f`` at ``(N, 3)`` points (negative inside the cavity), ``(N,)``."""
        return self._field(points[:, 0], points[:, 1], points[:, 2])[0]

    def _field(self, x: Tensor, y: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        p = self.p
        dx = x - p["ax"] * torch.sin(p["kx"] * z + p["px"])
        dy = y - p["ay"] * torch.sin(p["ky"] * z + p["py"])
        rho = torch.sqrt(dx * dx + dy * dy)
        theta = torch.atan2(dy, dx)
        fold = p["fa"] * (0.5 + 0.5 * torch.cos(p["fk"] * z + p["fp"])) ** _FOLD_POWER
        radius = (
            p["rm"]
            + p["ra"] * torch.sin(p["kr"] * z + p["pr"])
            - fold * (1.0 + 0.3 * torch.cos(theta - p["ft"]))
            + p["b2"] * torch.cos(2 * theta + p["p2"] + p["k2"] * z)
            + p["b3"] * torch.cos(3 * theta + p["p3"] + p["k3"] * z)
        )
        f = torch.maximum(rho - radius, torch.maximum(z - self.z_end, self.z_begin - z))
        return f, theta

    def pose(self, frame: int) -> np.ndarray:
        """``(4, 4)`` float64 ``T_world_cam`` of the endoscope at ``frame``."""
        if not 0 <= frame < self.num_frames:
            raise ValueError(f"frame {frame} is outside the sequence (0..{self.num_frames - 1})")
        return self._poses[frame].copy()

    def intrinsics(self, height: int, width: int) -> np.ndarray:
        """SCARED-like intrinsics at ``(height, width)``."""
        return endoscopy_intrinsics(height, width)

    def intersect(
        self,
        origins: Tensor,
        directions: Tensor,
        frame: int = 0,
        eps: float = 1e-3,
        max_steps: int = 300,
    ) -> Tensor:
        """First hit of rays with the cavity wall by sphere tracing.

        Steps are ``max(-f / L, s_min(t))`` with ``s_min = 0.2 mm + 0.004 t`` (so grazing
        rays converge; only a sliver of tissue thinner than ``s_min`` could be stepped
        over, and the folds are millimetres thick); a step that lands inside the tissue
        (``f > 0``) is refined by bisection to the crossing.

        Args:
            origins: ``(N, 3)`` world-space origins inside the cavity (an origin inside the
                tissue, ``f ≥ 0``, returns ``t = 0``).
            directions: ``(N, 3)`` unit directions.
            frame: ignored (the cavity is static); kept for the common scene interface.
            eps: a point with ``-eps < f ≤ 0`` counts as on the surface (mm).
            max_steps: iteration limit; rays still unresolved then get ``inf``.

        Returns:
            ``(N,)`` distance along the direction to the first hit (mm), ``inf`` if none.
        """
        o = origins.to(self.device, torch.float32)
        d = directions.to(self.device, torch.float32)
        hit_t, lo_t, state = self._sphere_trace(o, d, eps, max_steps)
        return self._bisect_overshoots(o, d, hit_t, lo_t, state)

    def _sphere_trace(
        self, o: Tensor, d: Tensor, eps: float, max_steps: int
    ) -> tuple[Tensor, Tensor, Tensor]:
        """March ``(N, 3)`` rays ``o + t d`` (see :meth:`intersect`), compacting the set of
        marching rays as they finish.

        Returns:
            ``(N,)`` each: the last ``t`` (the hit on the surface, or the first ``t`` inside
            the tissue for an overshoot), the last ``t`` still inside the cavity, and the
            state: 1 on the surface, 2 overshot, 3 lost (beyond the cavity or out of steps).
        """
        n = o.shape[0]
        dev = self.device
        hit_t = torch.full((n,), float("inf"), device=dev)
        lo_t = torch.zeros(n, device=dev)  # overshooting rays: last t inside the cavity
        state = torch.zeros(n, device=dev)  # 0 marching, 1 on the surface, 2 overshot, 3 lost
        inv_l = 1.0 / self.lipschitz
        t_max = (self.z_end - self.z_begin) * 2.0
        idx = torch.arange(n, device=dev)
        ta, prev, st = (
            torch.zeros(n, device=dev),
            torch.zeros(n, device=dev),
            torch.zeros(n, device=dev),
        )
        oa, da = o, d

        def retire(keep: Tensor) -> None:  # write finished rays back
            done = ~keep
            hit_t[idx[done]] = ta[done]
            lo_t[idx[done]] = prev[done]
            state[idx[done]] = torch.where(st[done] == 0, 3.0, st[done])

        for _ in range(max_steps):
            if idx.numel() == 0:
                break
            f = self.sdf(oa + ta[:, None] * da)
            marching = (st == 0).float()
            on = ((f > -eps) & (f <= 0)).float()
            over = (f > 0).float()
            lost = (ta > t_max).float()
            st = st + marching * (
                on + 2.0 * over * (1.0 - on) + 3.0 * lost * (1.0 - on) * (1.0 - over)
            )
            live = (st == 0).float()
            prev = prev + live * (ta - prev)
            ta = ta + live * torch.maximum(-f * inv_l, 0.2 + 0.004 * ta)
            n_live = int(live.sum())
            if n_live < 0.6 * idx.numel():  # compact the marching set
                keep = live > 0
                retire(keep)
                idx, ta, prev, st, oa, da = (
                    idx[keep],
                    ta[keep],
                    prev[keep],
                    st[keep],
                    oa[keep],
                    da[keep],
                )
        retire(torch.zeros_like(st, dtype=torch.bool))
        return hit_t, lo_t, state

    def _bisect_overshoots(
        self, o: Tensor, d: Tensor, hit_t: Tensor, lo_t: Tensor, state: Tensor
    ) -> Tensor:
        """``(N,)`` hit distances from :meth:`_sphere_trace`'s output: surface hits as they
        are, overshooting rays bisected between ``lo_t`` and ``hit_t`` to the crossing, inf
        for the lost ones."""
        result = torch.where(state == 1, hit_t, torch.full_like(hit_t, float("inf")))
        over = (state == 2).nonzero().squeeze(1)
        if over.numel():
            lo, hi = lo_t[over], hit_t[over]
            ob, db = o[over], d[over]
            for _ in range(8):  # the bracket is at most s_min wide: 8 halvings reach ~1 µm
                mid = 0.5 * (lo + hi)
                outside = (self.sdf(ob + mid[:, None] * db) > 0).float()
                hi = hi + outside * (mid - hi)
                lo = lo + (1.0 - outside) * (mid - lo)
            result[over] = 0.5 * (lo + hi)
        return result

    # ------------------------------------------------------------------ rendering
    def render(
        self,
        frame: int,
        side: str = "left",
        height: int = 256,
        width: int = 320,
        lighting: bool = True,
    ) -> dict[str, Tensor]:
        """Render ``frame`` (monocular: ``side`` must be ``"left"``).

        Returns:
            dict with ``rgb`` ``(H, W, 3)`` float in ``[0, 1]``, ``depth`` ``(H, W)`` z-depth
            in mm (0 = no hit), ``moving`` ``(H, W)`` all false.
        """
        if side != "left":
            raise ValueError("the endoscopy scene is monocular: side must be 'left'")
        return self.render_view(
            self.pose(frame), self.intrinsics(height, width), height, width, lighting
        )

    def render_view(
        self, T_world_cam: np.ndarray, K: np.ndarray, height: int, width: int, lighting: bool = True
    ) -> dict[str, Tensor]:
        """Render the cavity from any camera pose; returns the dict of :meth:`render`."""
        dev = self.device
        from depthstream.geometry import pixel_grid

        Kinv = torch.from_numpy(np.linalg.inv(K)).float().to(dev)
        T = torch.from_numpy(np.asarray(T_world_cam)).float().to(dev)
        rays_cam = (Kinv @ pixel_grid(height, width, device=dev)).T  # (HW, 3), z = 1
        norm = rays_cam.norm(dim=1, keepdim=True)
        dirs = (rays_cam / norm) @ T[:3, :3].T
        origin = T[:3, 3].expand_as(dirs)
        t = self.intersect(origin, dirs)
        hit = torch.isfinite(t)
        tt = torch.where(hit, t, torch.zeros_like(t))
        depth = tt / norm[:, 0]  # range -> z-depth
        pts = origin + tt[:, None] * dirs
        rgb = self._shade(
            pts, dirs, tt, hit, 0.5 * float(K[0, 0] + K[1, 1]), lighting, rays_cam[:, 2:] / norm
        )
        return {
            "rgb": rgb.view(height, width, 3),
            "depth": torch.where(hit, depth, torch.zeros_like(depth)).view(height, width),
            "moving": torch.zeros(height, width, dtype=torch.bool, device=dev),
        }

    def _shade(
        self,
        pts: Tensor,
        dirs: Tensor,
        r: Tensor,
        hit: Tensor,
        focal: float,
        lighting: bool,
        cos_axis: Tensor,
    ) -> Tensor:
        x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
        f0, theta = self._field(x, y, z)
        h = 0.02  # forward differences (f0 ≈ 0 on the surface)
        g = torch.stack(
            [
                self._field(x + h, y, z)[0] - f0,
                self._field(x, y + h, z)[0] - f0,
                self._field(x, y, z + h)[0] - f0,
            ],
            dim=1,
        )
        normal = -g / g.norm(dim=1, keepdim=True).clamp(min=1e-12)  # facing into the cavity
        cos_i = (-(normal * dirs).sum(1)).clamp(min=0.0)
        s = TEXTURE_SIZE
        u = (theta / (2 * math.pi) + 0.5) * (self.tiles_around * s)
        v = z / self.texel
        footprint = r / focal / cos_i.clamp(min=0.05).sqrt() / self.texel
        lod = torch.log2(footprint.clamp(min=1e-6))
        ids = torch.zeros_like(u, dtype=torch.long)
        base = self.atlas.sample(ids, u, v, lod)
        mottle = self.atlas.sample(ids + 1, u * 0.37 + 11.0, v * 0.37 + 5.0, lod + math.log2(0.37))
        albedo = (base * mottle * self.colour).clamp(0.0, 1.0)
        if lighting:
            falloff = (40.0 / r.clamp(min=3.0)) ** 2  # inverse-square, 1 at 40 mm
            diffuse = 0.04 + falloff * cos_i
            specular = 0.25 * falloff * cos_i**40  # Blinn-Phong, half vector = view direction
            colour = albedo * diffuse[:, None] + specular[:, None] * torch.tensor(
                [1.0, 0.95, 0.9], device=self.device
            )
            colour = colour * cos_axis**4  # vignetting
            colour = 1.0 - torch.exp(-1.8 * colour)  # soft exposure curve instead of clipping
        else:
            colour = albedo
        return torch.where(hit[:, None], colour, torch.zeros_like(colour)).clamp(0.0, 1.0)


def _look_rotation(forward: np.ndarray) -> np.ndarray:
    """Camera-to-world rotation whose z axis is ``forward`` and whose y axis points as
    close to world ``+y`` (down) as possible."""
    z = forward / np.linalg.norm(forward)
    x = np.cross(np.array([0.0, 1.0, 0.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _euler_yxz(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """``R_y(yaw) R_x(pitch) R_z(roll)`` in the camera frame."""
    cy, sy, cp, sp, cr, sr = (
        math.cos(yaw),
        math.sin(yaw),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(roll),
        math.sin(roll),
    )
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    Rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return Ry @ Rx @ Rz
