"""numpy reference of the SSR marches of ``kernels/ssr.cl`` (tests, debugging).

The same math as the kernels, step for step, in float64 and one pixel at a time (fine for the
small images of the tests; a 32x24 frame takes a fraction of a second). Inputs are the pack
outputs as numpy arrays (``ssr_depth`` (H, W) float32, ``ssr_normal`` (2, H, W), ``ssr_material``
(2, H, W), ``ssr_color`` (3, H, W) float16) and the camera; :func:`march` returns the kernel's
outputs: ``ssr`` (4, H, W), ``ssr_status`` (H, W) int32, ``ssr_hit_px`` (2, H, W), ``ssr_steps``
(H, W) int32.

The kernel works in float32, so a sample that lies within rounding of a depth or pixel
boundary may decide differently: compare statistically (tests/test_ssr.py says how).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from ssr_cl.passes.hiz import pixel_spans
from ssr_cl.passes.pack import oct_decode
from ssr_cl.ssr_methods import method as ssr_method
from ssr_cl.ssr_params import (
    MAX_REFINE_STEPS,
    MAX_STEPS_LIMIT,
    STATUS_BACKFACE,
    STATUS_HIT,
    STATUS_MAX_DISTANCE,
    STATUS_OFFSCREEN,
    STATUS_REJECTED,
    STATUS_SKIPPED,
    STATUS_STEP_CAP,
    SsrParams,
)

HALF_MAX = 65504.0
PLANE_EPS = 1e-5  # kernels/ssr.cl SSR_PLANE_EPS: float32 rounding of a height above a plane
SILHOUETTE_NV = 0.15  # kernels/ssr.cl HIZ_SILHOUETTE_NV


def noise(x: int, y: int, seed: int = 0) -> float:
    """``ssr_noise`` of kernels/ssr.cl: interleaved-gradient noise, in float32 as there (the
    same operations in the same order, no contraction, so the value is the kernel's exactly)."""
    f = np.float32
    sh = f(5.588238) * f(seed & 63)
    a = f(0.06711056) * (f(x) + sh) + f(0.00583715) * (f(y) + sh)
    a = a - np.floor(a)
    b = f(52.9829189) * a
    b = b - np.floor(b)
    return float(b) if b < f(1.0) else 0.0


def _smoothstep01(v: float) -> float:
    v = min(max(v, 0.0), 1.0)
    return v * v * (3.0 - 2.0 * v)


class _Camera:
    """The fields of ``struct Camera`` the march uses, in float64."""

    def __init__(self, camera):
        if hasattr(camera, "pack"):
            camera = camera.pack()
        c = np.asarray(camera).reshape(-1)[0]
        self.w2v = np.asarray(c["world_to_view"], dtype=np.float64).reshape(4, 4)
        self.width = float(c["width"])
        self.height = float(c["height"])
        self.near = float(c["near_plane"])
        self.far = float(c["far_plane"])
        self.tan = float(c["tan_half_fov_y"])
        self.aspect = float(c["aspect"])

    def reconstruct(self, x: int, y: int, depth: float) -> np.ndarray:
        ndc_x = 2.0 * (x + 0.5) / self.width - 1.0
        ndc_y = 1.0 - 2.0 * (y + 0.5) / self.height
        return np.array([ndc_x * self.tan * self.aspect, ndc_y * self.tan, -1.0]) * depth

    def to_pixel(self, p: np.ndarray) -> tuple[float, float]:
        inv = 1.0 / (-p[2])
        ndc_x = p[0] * inv / (self.tan * self.aspect)
        ndc_y = p[1] * inv / self.tan
        return (ndc_x + 1.0) * 0.5 * self.width, (1.0 - ndc_y) * 0.5 * self.height


class _Frame:
    def __init__(self, camera, depth, normal, material, color, params: SsrParams):
        self.cam = _Camera(camera)
        self.depth = np.asarray(depth, dtype=np.float64)
        self.H, self.W = self.depth.shape
        self.enc = np.asarray(normal, dtype=np.float64)
        self.rough = np.asarray(material, dtype=np.float64)[0]
        self.color = np.asarray(color, dtype=np.float64)
        self.p = params
        self.spans = None  # the hiz method's pixel depth spans, made on first use
        self.conf_scale: dict = {}  # (x, y) -> the hiz method's fades of a hit's confidence

    # -- shared pieces ------------------------------------------------------------------------
    def on_screen(self, px, py) -> bool:
        return 0.0 <= px < self.W and 0.0 <= py < self.H

    def normal_view(self, x: int, y: int):
        e = self.enc[:, y, x]
        if not (abs(e[0]) <= 1.0 and abs(e[1]) <= 1.0):
            return None
        return self.cam.w2v[:3, :3] @ oct_decode(e)

    def setup(self, x: int, y: int):
        d = self.depth[y, x]
        if not (d > 0.0 and d < math.inf):
            return None
        if not (self.rough[y, x] <= np.float32(self.p.roughness_cutoff)):
            return None
        n = self.normal_view(x, y)
        if n is None:
            return None
        pos = self.cam.reconstruct(x, y, d)
        v = pos / np.linalg.norm(pos)
        ndv = float(n @ v)
        if not ndv < 0.0:
            return None
        r = v - 2.0 * ndv * n
        r /= np.linalg.norm(r)
        self.plane = (n, float(n @ pos))  # the tangent plane, for self_hit
        return pos + n * (self.p.start_offset * d), r

    def self_hit(self, ix: int, iy: int, db: float) -> bool:
        """``ssr_self_hit``: the surface at (ix, iy) lies less than (self_hit + PLANE_EPS) * db
        above the march's own tangent plane, or below it."""
        n, c = self.plane
        h = float(n @ self.cam.reconstruct(ix, iy, db)) - c
        return not h > (self.p.self_hit + PLANE_EPS) * db

    def buffer_depth(self, px, py) -> float:
        return self.depth[int(py), int(px)]

    def accept(self, px, py, r) -> int:
        ix, iy = int(px), int(py)
        dh = self.depth[iy, ix]
        if not (dh > 0.0 and dh < math.inf):
            return STATUS_REJECTED
        n = self.normal_view(ix, iy)
        if n is None:
            return STATUS_REJECTED
        return STATUS_BACKFACE if float(n @ r) > 0.0 else STATUS_HIT

    def confidence(self, px, py, t) -> float:
        p = self.p
        edge = 1.0
        if p.edge_fade > 0:
            u, v = px / self.W, py / self.H
            edge = _smoothstep01(min(u, 1 - u, v, 1 - v) / p.edge_fade)
        rel = 1.0 - t / p.max_distance
        dist = _smoothstep01(rel / p.distance_fade) if p.distance_fade > 0 else float(rel >= 0)
        return min(max(edge * dist, 0.0), 1.0)

    def hit_test(self, x, y, px, py, za, zb) -> bool:
        ix, iy = int(px), int(py)
        if ix == x and iy == y:
            return False
        db = self.depth[iy, ix]
        thick = self.p.thickness + self.p.thickness_depth * db
        return max(za, zb) >= db and min(za, zb) <= db + thick and not self.self_hit(ix, iy, db)

    # -- linear ---------------------------------------------------------------------------------
    def linear(self, x: int, y: int):
        """(status, hit_px or None, t_hit, steps) of pixel (x, y)."""
        start = self.setup(x, y)
        if start is None:
            return STATUS_SKIPPED, None, 0.0, 0
        o, r = start
        p, cam = self.p, self.cam
        cap = min(p.max_steps, MAX_STEPS_LIMIT)
        n_dist = math.ceil(p.max_distance / p.step_length) if math.isfinite(p.max_distance) else math.inf
        capped = not n_dist <= cap
        n = cap if capped else int(n_dist)
        jit = p.jitter * noise(x, y, p.seed)
        status, steps = (STATUS_STEP_CAP if capped else STATUS_MAX_DISTANCE), n
        t_prev, d_prev, t_hit, hp = 0.0, -o[2], 0.0, None
        for s in range(1, n + 1):
            t = min((s + jit) * p.step_length, p.max_distance)
            q = o + r * t
            dq = -q[2]
            if not (cam.near <= dq <= cam.far):
                status, steps = STATUS_OFFSCREEN, s
                break
            px, py = cam.to_pixel(q)
            if not self.on_screen(px, py):
                status, steps = STATUS_OFFSCREEN, s
                break
            if self.hit_test(x, y, px, py, d_prev, dq):
                status, steps, t_hit, hp = STATUS_HIT, s, t, (px, py)
                break
            t_prev, d_prev = t, dq
        if status != STATUS_HIT:
            return status, None, 0.0, steps

        def state(t):
            q = o + r * t
            px, py = cam.to_pixel(q)
            if not self.on_screen(px, py):
                return -1
            if int(px) == x and int(py) == y:
                return 0
            db = self.buffer_depth(px, py)
            return int(-q[2] >= db and not self.self_hit(int(px), int(py), db))

        lo, hi = t_prev, t_hit
        s_hi, s_lo = state(hi), state(lo)
        if s_lo >= 0 and s_hi >= 0 and s_lo != s_hi:
            for _ in range(min(max(p.refine_steps, 0), MAX_REFINE_STEPS)):
                mid = 0.5 * (lo + hi)
                if state(mid) == s_hi:
                    hi = mid
                else:
                    lo = mid
            rx, ry = cam.to_pixel(o + r * hi)
            if self.on_screen(rx, ry) and (int(rx) != x or int(ry) != y):
                hp, t_hit = (rx, ry), hi
        return self.accept(hp[0], hp[1], r), hp, t_hit, steps

    def screen_ray(self, o, r):
        """``ssr_screen_ray``: the ray of dda and hiz, clipped to the near and far planes and
        the frustum's reach, projected: (p0, delta, k0, k1, q0, dq, clipped)."""
        p, cam = self.p, self.cam
        d0 = -o[2]
        len3, clipped = p.max_distance, False
        if r[2] > 0:
            ln = (d0 - cam.near) / r[2]
            if ln < len3:
                len3, clipped = ln, True
        elif r[2] < 0:
            ln = (cam.far - d0) / -r[2]
            if ln < len3:
                len3, clipped = ln, True
        ta = cam.tan * cam.aspect
        reach = np.linalg.norm(o) + cam.far * math.sqrt(1 + cam.tan**2 + ta**2)
        if reach < len3:
            len3, clipped = reach, True
        e = o + r * max(len3, 0.0)
        k0, k1 = 1.0 / d0, 1.0 / max(-e[2], cam.near)
        p0, p1 = np.array(cam.to_pixel(o)), np.array(cam.to_pixel(e))
        delta = p1 - p0
        if delta @ delta < 1e-4:
            delta = p1 + 0.01 - p0
        return p0, delta, k0, k1, o * k0, e * k1 - o * k0, clipped

    # -- dda ------------------------------------------------------------------------------------
    def dda(self, x: int, y: int):
        start = self.setup(x, y)
        if start is None:
            return STATUS_SKIPPED, None, 0.0, 0
        o, r = start
        p, cam = self.p, self.cam
        d0 = -o[2]
        if not (cam.near <= d0 <= cam.far):
            return STATUS_OFFSCREEN, None, 0.0, 0
        p0, delta, k0, k1, q0, dq, clipped = self.screen_ray(o, r)
        length = max(abs(delta[0]), abs(delta[1]))
        dk = k1 - k0
        jit = p.jitter * noise(x, y, p.seed) if np.float32(p.stride) > 1.0 else 0.0
        half_u = 0.5 * p.stride / length
        cap = min(p.max_steps, MAX_STEPS_LIMIT)

        status, steps, u_prev, u_hit, hp = STATUS_STEP_CAP, cap, 0.0, 0.0, None
        for s in range(1, cap + 1):
            u = (s + jit) * p.stride / length
            if u > 1.0:
                status, steps = (STATUS_OFFSCREEN if clipped else STATUS_MAX_DISTANCE), s - 1
                break
            px, py = p0 + delta * u
            if not self.on_screen(px, py):
                status, steps = STATUS_OFFSCREEN, s
                break
            za = 1.0 / (k0 + dk * u_prev)
            zb = 1.0 / (k0 + dk * min(u + half_u, 1.0))
            if self.hit_test(x, y, px, py, za, zb):
                status, steps, u_hit, hp = STATUS_HIT, s, u, (px, py)
                break
            u_prev = u
        if status == STATUS_STEP_CAP and (cap + 1 + jit) * p.stride / length > 1.0:
            status = STATUS_OFFSCREEN if clipped else STATUS_MAX_DISTANCE
        if status != STATUS_HIT:
            return status, None, 0.0, steps

        def state(u):
            px, py = p0 + delta * u
            if not self.on_screen(px, py):
                return -1
            if int(px) == x and int(py) == y:
                return 0
            db = self.buffer_depth(px, py)
            return int(1.0 / (k0 + dk * u) >= db and not self.self_hit(int(px), int(py), db))

        lo, hi = u_prev, min(u_hit + half_u, 1.0)
        s_hi, s_lo = state(hi), state(lo)
        if s_lo >= 0 and s_hi >= 0 and s_lo != s_hi:
            for _ in range(min(max(p.refine_steps, 0), MAX_REFINE_STEPS)):
                mid = 0.5 * (lo + hi)
                if state(mid) == s_hi:
                    hi = mid
                else:
                    lo = mid
            rx, ry = p0 + delta * hi
            if self.on_screen(rx, ry) and (int(rx) != x or int(ry) != y):
                hp, u_hit = (rx, ry), hi
        ph = (q0 + dq * u_hit) / (k0 + dk * u_hit)
        t_hit = float(np.linalg.norm(ph - o))
        return self.accept(hp[0], hp[1], r), hp, t_hit, steps

    # -- hiz ----------------------------------------------------------------------------------------
    def plane_hit(self, ix, iy, db, pa, pb, za, zb, th):
        """``hiz_plane_hit``: None when the ray from pa (depth za) to pb (depth zb) in pixel
        (ix, iy) misses its tangent plane (in front all the way, or behind by more than th),
        else (behind as a share of th, the silhouette fade)."""
        n = self.normal_view(ix, iy)
        if n is None:
            return 0.0, 1.0
        cam = self.cam
        ta = cam.tan * cam.aspect

        def ray_dir(px, py):
            return np.array([(px * 2.0 / cam.width - 1.0) * ta, (1.0 - py * 2.0 / cam.height) * cam.tan, -1.0])

        c = ray_dir(ix + 0.5, iy + 0.5)
        npd = float(n @ c) * db
        nv = -float(n @ c) / float(np.linalg.norm(c))
        facing = _smoothstep01(nv / SILHOUETTE_NV)
        with np.errstate(divide="ignore", invalid="ignore"):
            da, dbb = npd / float(n @ ray_dir(*pa)), npd / float(n @ ray_dir(*pb))
        if not (0 < da < math.inf and 0 < dbb < math.inf):
            return 0.0, facing
        fa, fb = za - da, zb - dbb
        if (fa <= 0) != (fb <= 0):
            return 0.0, facing
        f = min(fa, fb)
        if f < 0 or f > th:
            return None
        return f / th, facing

    def pixels(self, x: int, y: int):
        """The ``hiz`` method without its pyramid: the ray of ``dda`` (also clipped to the screen)
        visits every pixel it crosses, each tested as a [lowest, highest + thickness] depth span
        (``ssr_cl.passes.hiz.pixel_spans``). The hierarchy of ``ssr_hiz`` may only skip what this
        finds empty, so the two agree (steps differ: cells there, pixels here; no step cap)."""
        start = self.setup(x, y)
        if start is None:
            return STATUS_SKIPPED, None, 0.0, 0
        o, r = start
        p, cam = self.p, self.cam
        d0 = -o[2]
        if not (cam.near <= d0 <= cam.far):
            return STATUS_OFFSCREEN, None, 0.0, 0
        p0, delta, k0, k1, q0, dq, clipped = self.screen_ray(o, r)
        with np.errstate(divide="ignore"):
            uc = min(((self.W - p0[0]) / delta[0]) if delta[0] > 0 else (-p0[0] / delta[0]) if delta[0] < 0 else math.inf,
                     ((self.H - p0[1]) / delta[1]) if delta[1] > 0 else (-p0[1] / delta[1]) if delta[1] < 0 else math.inf)
        if uc < 1.0:
            k1, delta, dq, clipped = k0 + (k1 - k0) * uc, delta * uc, dq * uc, True
        dk = k1 - k0
        eps = 0.01 / max(abs(delta[0]), abs(delta[1]))
        if self.spans is None:
            self.spans = pixel_spans(SimpleNamespace(world_to_view=cam.w2v, tan_half_fov_y=cam.tan),
                                     self.depth, self.enc)
        lo_d, hi_d = self.spans
        u, visits = 0.0, 0
        for visits in range(1, 4 * (self.W + self.H) + 8):
            if u > 1.0:
                return (STATUS_OFFSCREEN if clipped else STATUS_MAX_DISTANCE), None, 0.0, visits - 1
            px, py = p0 + delta * u
            if not self.on_screen(px, py):
                return STATUS_OFFSCREEN, None, 0.0, visits
            ix, iy = int(px), int(py)
            bounds = []
            for axis, c in ((0, ix), (1, iy)):
                if delta[axis] != 0:
                    bounds.append(((c + 1 if delta[axis] > 0 else c) - p0[axis]) / delta[axis])
            ue = max(min(bounds, default=math.inf), u)
            ub = min(ue, 1.0)
            za, zb = 1.0 / (k0 + dk * u), 1.0 / (k0 + dk * ub)
            zl, zh = min(za, zb), max(za, zb)
            c_lo, c_hi = lo_d[iy, ix], hi_d[iy, ix]
            db = self.depth[iy, ix]
            if ((ix, iy) != (x, y) and zh >= c_lo and zl <= c_hi + p.thickness + p.thickness_depth * c_hi
                    and not self.self_hit(ix, iy, db)):
                plane = self.plane_hit(ix, iy, db, (px, py), tuple(p0 + delta * ub), za, zb,
                                       p.thickness + p.thickness_depth * db)
                if plane is not None:
                    with np.errstate(divide="ignore", invalid="ignore"):
                        uh = (1.0 / db - k0) / dk if dk != 0 else u
                    uh = max(u, min(uh, ub - eps))
                    hx, hy = p0 + delta * uh
                    hp = (min(max(hx, ix), ix + 0.9999), min(max(hy, iy), iy + 0.9999))
                    ph = (q0 + dq * uh) / (k0 + dk * uh)
                    behind, facing = plane
                    self.conf_scale[(x, y)] = (1.0 - _smoothstep01(behind)) * facing
                    return self.accept(hp[0], hp[1], r), hp, float(np.linalg.norm(ph - o)), visits
            u = ue + eps
        return STATUS_STEP_CAP, None, 0.0, visits


def march(camera, ssr_depth, ssr_normal, ssr_material, ssr_color, params: SsrParams | None = None,
          method: str = "linear") -> dict[str, np.ndarray]:
    """Run one march over every pixel; returns the outputs of the kernel (see module doc)."""
    params = params if params is not None else SsrParams()
    f = _Frame(camera, ssr_depth, ssr_normal, ssr_material, ssr_color, params)
    trace = getattr(f, ssr_method(method).reference)
    H, W = f.H, f.W
    out = np.zeros((4, H, W))
    status = np.zeros((H, W), np.int32)
    hit_px = np.full((2, H, W), -1.0)
    steps = np.zeros((H, W), np.int32)
    for y in range(H):
        for x in range(W):
            st, hp, t, n = trace(x, y)
            status[y, x], steps[y, x] = st, n
            if st == STATUS_HIT:
                hit_px[:, y, x] = hp
                ix, iy = int(hp[0]), int(hp[1])
                c = f.color[:, iy, ix]
                out[:3, y, x] = np.where(np.isnan(c), 0.0, np.clip(c, -HALF_MAX, HALF_MAX))
                out[3, y, x] = f.confidence(hp[0], hp[1], t) * f.conf_scale.get((x, y), 1.0)
    return {"ssr": out, "ssr_status": status, "ssr_hit_px": hit_px, "ssr_steps": steps}
