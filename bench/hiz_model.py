"""A model of the hiz march's traversal in Python: cell visits a ray under other rules.

    python -m bench.hiz_model [--scene scenes/mirror_floor.toml ...] [--width 1280 --height 720]
                              [--rays 1500] [--seed 1] [--device SPEC]

Not the kernel: a float64 port of ``ssr_hiz``'s loop (kernels/ssr.cl) over the numpy pyramid
(``ssr_cl.passes.hiz.pyramid_reference``) of one real frame (``bench.ssr.render_packed``), for
asking how many cells a ray would visit under a rule before writing it in OpenCL. Its
``today`` rule is the kernel's: on every ray of a small frame its visits equal the debug
kernel's ``ssr_steps`` (``tests/test_hiz_model.py``). The other rules:

- ``planes``: a coarse cell whose (lowest, highest) the ray's depth interval overlaps is still
  skipped when the ray's segment over it is in front of the cell's dominant plane and misses
  the depth range of the cell's other pixels (the planar cells of ``docs/architecture.md``:
  pixels whose tangent plane faces the camera, grouped by normal, with the nearest offset);
- ``climb``: after a cell, up a level for each trailing zero bit of the boundary it left by
  (at most 3) instead of one level at a parent's edge;
- ``planes+climb``: both;
- ``whole+climb``: the climb, and the plane test only for cells wholly on one plane (no other
  pixels): what a cell of today's 8 bytes could carry (the plane's offset and its normal's
  code in place of the depth range), with no room for the other pixels' range.

A rule may only skip what cannot be hit: each rule's outcomes (hit, off screen, end of the
ray, step cap) are compared with ``today``'s, ray by ray. Reported per scene: visits a ray,
their ratio to today's, and the rays whose outcome differs (0 for a conservative rule).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / "scenes" / "mirror_floor.toml"
RULES = ("today", "planes", "climb", "planes+climb", "whole+climb")
CLIMB = 3  # the most levels the climb rule goes up after a cell
MIN_NV = 0.02  # a pixel's plane counts when |n . v| >= MIN_NV |n| |v| at its centre


class TraversalModel:
    """One frame's pyramid, plane cells and rays (``camera``: its ``CameraMatrices``;
    ``packed``: the pack outputs, as ``bench.ssr.render_packed`` returns them)."""

    def __init__(self, camera, packed, params=None):
        from ssr_cl.graph.images import hiz_levels
        from ssr_cl.passes.hiz import pyramid_reference
        from ssr_cl.passes.pack import oct_decode
        from ssr_cl.ssr_params import SsrParams
        from ssr_cl.ssr_reference import _Frame  # the numpy reference's set-up and tests

        self.p = params or SsrParams()
        self.frame = _Frame(camera, packed["ssr_depth"], packed["ssr_normal"], packed["ssr_material"],
                            packed["ssr_color"], self.p)
        c = self.frame.cam
        self.W, self.H = int(c.width), int(c.height)
        self.ta, self.tt = c.tan * c.aspect, c.tan
        self.levels = pyramid_reference(camera, packed["ssr_depth"], packed["ssr_normal"])
        self.depth = np.asarray(packed["ssr_depth"], np.float64)
        # each pixel's tangent plane in screen form: h = a px + b py + c + e k > 0 in front
        W, H = self.W, self.H
        enc = np.asarray(packed["ssr_normal"], np.float64)
        geo = (self.depth > 0) & (self.depth < np.inf)
        valid = geo & (np.abs(enc[0]) <= 1) & (np.abs(enc[1]) <= 1)
        n = oct_decode(np.where(valid, enc, 0).reshape(2, -1).T).reshape(H, W, 3) @ c.w2v[:3, :3].T
        n = n.astype(np.float32).astype(np.float64)  # pixels of one normal: the same bits
        A, B = n[..., 0] * 2 * self.ta / W, -n[..., 1] * 2 * self.tt / H
        C = -n[..., 0] * self.ta + n[..., 1] * self.tt - n[..., 2]
        xs, ys = np.arange(W)[None, :], np.arange(H)[:, None]
        gc = A * (xs + 0.5) + B * (ys + 0.5) + C
        view = np.sqrt(((xs + 0.5) * 2 / W - 1) ** 2 * self.ta ** 2 + (1 - (ys + 0.5) * 2 / H) ** 2 * self.tt ** 2 + 1)
        ok = valid & (np.abs(gc) >= MIN_NV * view)
        for dx in (0, 1):
            for dy in (0, 1):  # the same side of the plane at the pixel's corners
                ok &= np.sign(A * (xs + dx) + B * (ys + dy) + C) == np.sign(gc)
        s = -np.sign(gc)
        key = np.where(ok[..., None], np.stack([s * A, s * B, s * C], -1), np.nan)
        e = np.where(ok, np.abs(gc * self.depth), np.nan)
        lo, hi = self.levels[0]
        rest = (np.where(ok, np.inf, lo), np.where(ok, -np.inf, hi))
        self.planes = [(key, e, *rest)]
        for level, (w, h, _) in enumerate(hiz_levels(W, H)[1:], start=1):
            self.planes.append(self._merge(self.planes[-1], self.levels[level - 1], w, h))
        self.nlev = len(self.levels)

    @staticmethod
    def _merge(child, spans, w, h):
        """A level of plane cells from the one below: the plane most of the 2 x 2 children
        share (first of equals), its smallest e, and the depth range of the rest."""
        key, e, rlo, rhi = child
        lo, hi = spans
        sh, sw = lo.shape
        ys = np.minimum(2 * np.arange(h)[:, None] + np.array([0, 0, 1, 1]), sh - 1)
        xs = np.minimum(2 * np.arange(w)[:, None] + np.array([0, 1, 0, 1]), sw - 1)
        def pick(a):  # the 4 children of every cell: (h, w, 4, ...)
            return a[ys[:, None, :], xs[None, :, :]]

        ck, ce = pick(key), pick(e)
        has = np.isfinite(ck).all(-1)
        eq = np.all(ck[..., :, None, :] == ck[..., None, :, :], -1) & has[..., :, None]
        d = np.argmax(eq.sum(-1), axis=2)
        dom = np.take_along_axis(ck, d[..., None, None], 2)[:, :, 0]
        same = has & np.all(ck == dom[:, :, None, :], -1)
        any_plane = same.any(-1)
        return (np.where(any_plane[..., None], dom, np.nan),
                np.where(any_plane, np.where(same, ce, np.inf).min(-1), np.nan),
                np.where(same, pick(rlo), pick(lo)).min(-1), np.where(same, pick(rhi), pick(hi)).max(-1))

    def _screen_ray(self, o, r):
        """``hiz_ray_lanes`` (kernels/ssr.cl): the ray clipped to the frustum, its reach and
        the screen; (p0x, p0y, dx, dy, k0, dk, clipped) with 1/w = k0 + dk u."""
        c, W, H, ta, tt = self.frame.cam, self.W, self.H, self.ta, self.tt
        d0 = -o[2]
        length = self.p.max_distance
        to_plane = ((d0 - c.near) / abs(r[2]) if r[2] > 0 else (c.far - d0) / abs(r[2])) if r[2] else math.inf
        clipped = to_plane < length
        length = min(length, to_plane)
        reach = float(np.linalg.norm(o)) + c.far * math.sqrt(1 + tt * tt + ta * ta)
        clipped |= reach < length
        length = max(min(length, reach), 0.0)
        end = o + r * length
        k0, kb = 1 / d0, 1 / -end[2]
        k1 = kb if -end[2] >= c.near else 1 / c.near
        sx, sy = 0.5 * W / ta, 0.5 * H / tt
        px0, py0 = o[0] * k0 * sx + W / 2, -o[1] * k0 * sy + H / 2
        px1, py1 = end[0] * kb * sx + W / 2, -end[1] * kb * sy + H / 2
        if (px1 - px0) ** 2 + (py1 - py0) ** 2 < 1e-4:
            px1, py1 = px1 + 0.01, py1 + 0.01
        dx, dy = px1 - px0, py1 - py0
        ucx = ((W - px0) if dx > 0 else -px0) / dx if dx else math.inf
        ucy = ((H - py0) if dy > 0 else -py0) / dy if dy else math.inf
        uc = min(ucx, ucy)
        if uc < 1:
            k1, dx, dy = k0 + (k1 - k0) * uc, dx * uc, dy * uc
        return px0, py0, dx, dy, k0, k1 - k0, clipped or uc < 1

    def march(self, x: int, y: int, rule: str = "today"):
        """(cell visits, outcome) of pixel (x, y)'s ray: outcome "hit" (a level-0 hit, before
        the finish's verdict), "offscreen", "end" or "cap"; None when the pixel has no ray."""
        start = self.frame.setup(x, y)
        if start is None:
            return None
        whole = rule.startswith("whole")
        planes, climb = "planes" in rule or whole, "climb" in rule
        p0x, p0y, dx, dy, k0, dk, _ = self._screen_ray(*start)
        eps = 0.01 / max(abs(dx), abs(dy))
        idx, idy = (1 / dx if dx else math.inf), (1 / dy if dy else math.inf)
        th, thd = self.p.thickness, self.p.thickness_depth
        u, level = 0.0, 0
        for steps in range(1, min(self.p.max_steps, 4096) + 1):
            if u > 1:
                return steps - 1, "end"
            px, py = p0x + dx * u, p0y + dy * u
            if not (0 <= px < self.W and 0 <= py < self.H):
                return steps, "offscreen"
            ix, iy = int(px), int(py)
            cx, cy, size = ix >> level, iy >> level, float(1 << level)
            bx, by = (cx + 1 if dx > 0 else cx), (cy + 1 if dy > 0 else cy)
            ux = (bx * size - p0x) * idx if dx else math.inf
            uy = (by * size - p0y) * idy if dy else math.inf
            ue = max(min(ux, uy), u)
            ub = min(ue, 1.0)
            ka, kb = k0 + dk * u, k0 + dk * ub
            za, zb = 1 / ka, 1 / kb
            lo, hi = self.levels[level][0][cy, cx], self.levels[level][1][cy, cx]
            own = level == 0 and ix == x and iy == y
            overlap = not own and max(za, zb) >= lo and min(za, zb) <= hi + th + thd * hi
            if overlap and planes and level > 0:
                key, e, rlo, rhi = (a[cy, cx] for a in self.planes[level])
                qx, qy = p0x + dx * ub, p0y + dy * ub
                front = np.isfinite(e) and (key[0] * px + key[1] * py + key[2] + e * ka > 0
                                            and key[0] * qx + key[1] * qy + key[2] + e * kb > 0)
                rest = max(za, zb) >= rlo and min(za, zb) <= rhi + th + thd * rhi
                no_plane = not np.isfinite(e)
                if whole:  # only a cell with nothing but its plane
                    overlap = not (front and rlo == math.inf)
                else:
                    overlap = rest or not (front or no_plane)
            if overlap and level > 0:
                level -= 1
                continue
            if overlap:
                db = self.depth[iy, ix]
                if not self.frame.self_hit(ix, iy, db) and self.frame.plane_hit(
                        ix, iy, db, (px, py), (p0x + dx * ub, p0y + dy * ub), za, zb, th + thd * db) is not None:
                    return steps, "hit"
            u = ue + eps
            edge = bx if ux <= uy else by
            for k in range(CLIMB if climb else 1):
                if level + 1 >= self.nlev or (edge >> k) & 1:
                    break
                level += 1
        return min(self.p.max_steps, 4096), "cap"


def sample_rays(packed, params, n: int, seed: int) -> np.ndarray:
    """Up to ``n`` (y, x) pixels that start a ray (geometry no rougher than the cut-off)."""
    depth = np.asarray(packed["ssr_depth"])
    rough = np.asarray(packed["ssr_material"], np.float64)[0]
    cand = np.argwhere((depth > 0) & (depth < np.inf) & (rough <= params.roughness_cutoff))
    rng = np.random.default_rng(seed)
    return cand[rng.choice(len(cand), min(n, len(cand)), replace=False)] if len(cand) else cand


def compare_rules(model: TraversalModel, pixels, rules=RULES) -> dict:
    """Per rule: visits a ray, and the rays whose outcome differs from ``today``'s."""
    runs = {rule: [model.march(int(x), int(y), rule) for y, x in pixels] for rule in rules}
    base = runs["today"]
    out = {}
    for rule, res in runs.items():
        kept = [(r, b) for r, b in zip(res, base) if r is not None]
        visits = float(np.mean([r[0] for r, _ in kept])) if kept else 0.0
        out[rule] = {"visits": visits, "rays": len(kept),
                     "outcome_differs": sum(r[1] != b[1] for r, b in kept)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.hiz_model", description=__doc__.splitlines()[0])
    ap.add_argument("--scene", action="append", default=None, help="scene TOML, repeatable (default mirror_floor)")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--rays", type=int, default=1500, help="rays sampled a scene (default 1500)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--device", default=None, metavar="SPEC", help="the device that renders the frame")
    args = ap.parse_args(argv)
    from bench.ssr import render_packed
    from ssr_cl.ssr_params import SsrParams

    params = SsrParams()
    for scene in args.scene or [str(DEFAULT_SCENE)]:
        cam, packed = render_packed(scene, args.width, args.height, args.device)
        t = time.perf_counter()
        model = TraversalModel(cam, packed, params)
        rows = compare_rules(model, sample_rays(packed, params, args.rays, args.seed))
        today = rows["today"]["visits"] or 1.0
        print(f"{Path(scene).name} {args.width}x{args.height}, {rows['today']['rays']} rays, "
              f"{model.nlev} levels ({time.perf_counter() - t:.1f} s)")
        print("| rule | visits a ray | / today | outcomes not today's |\n| --- | --- | --- | --- |")
        for rule, r in rows.items():
            print(f"| {rule} | {r['visits']:.2f} | {r['visits'] / today:.3f} | {r['outcome_differs']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
