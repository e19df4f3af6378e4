"""Textures: decoding, mip chains, the one texture store the kernels read, and numpy
references of what the kernels compute (bilinear and trilinear lookups, ray-cone LOD).

No OpenCL here (the layers test imports it without pyopencl).

The store (``TextureStore``, uploaded by ``ssr_cl.geometry``) is one flat array of RGBA
float16 texels holding every level of every texture, and a table of ``TEX_INFO_INTS`` int32
a texture::

    [levels, wrap_s, wrap_t, lod_size, (offset, width, height) x MAX_LEVELS]

``lod_size`` is ``0.5 log2(width * height)`` of level 0 as float32 bits (the texture's part
of the ray-cone level).

``offset`` counts texels (4 halves each) from the start of the store. Level 0 is the image,
level k+1 halves level k (2x2 box filter of linear values, odd edges clamp). Texel rows go
from the top of the image (glTF's UV origin is the upper-left corner: texel row =
``v * height``). Colour textures (base colour, emissive) are decoded from sRGB to linear when
they are loaded, so filtering happens in linear space; data textures (metallic-roughness,
occlusion, normal) keep their values / 255.

Wrap modes are glTF's sampler values, coded 0 repeat (10497), 1 clamp-to-edge (33071),
2 mirrored repeat (33648).

Level of detail by ray cones (Akenine-Moller et al., "Texture Level of Detail Strategies for
Real-Time Ray Tracing", Ray Tracing Gems, 2019, eq. 20.22 / 20.23): a primary ray's cone has
spread angle ``gamma = atan(2 tan(fov_y / 2) / H)``; at a hit at distance ``d`` its width is
``W = 2 d tan(gamma / 2)``, and the level is ``lambda = Delta0 + log2(W) - log2(|n . r|)``
with ``Delta0 = 0.5 log2(t_a / p_a)``: ``t_a`` the triangle's area in texels
(``width * height * uv area``), ``p_a`` its world area, ``n`` its geometric normal and ``r``
the unit ray direction. ``triangle_lod_bias`` is the texture-independent part
``0.5 log2(uv area / world area)``; the kernel adds ``0.5 log2(width * height)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

MAX_LEVELS = 16  # 32768^2 at most
TEX_INFO_INTS = 4 + 3 * MAX_LEVELS
WRAP_CODES = {10497: 0, 33071: 1, 33648: 2}  # glTF sampler wrap value -> kernel code
REPEAT, CLAMP, MIRROR = 0, 1, 2


# ---------------------------------------------------------------------------------------------
# Colour
# ---------------------------------------------------------------------------------------------
def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """The sRGB transfer function inverted (IEC 61966-2-1), for values in [0, 1]."""
    x = np.asarray(x, dtype=np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


# ---------------------------------------------------------------------------------------------
# Textures and mip chains
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Texture:
    """One texture image: ``pixels`` (H, W, 4) float32, linear (already decoded if it was
    sRGB), rows from the top; ``wrap`` the kernel codes of (s, t)."""

    pixels: np.ndarray
    wrap: tuple[int, int] = (REPEAT, REPEAT)
    name: str = ""

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)"""
        return int(self.pixels.shape[1]), int(self.pixels.shape[0])


def texture_from_image(image, srgb: bool, wrap=(REPEAT, REPEAT), name: str = "") -> Texture:
    """A ``Texture`` from a PIL image or a (H, W[, C]) uint8 / float array in [0, 1].

    Grey images fill R, G and B; a missing alpha is 1. ``srgb``: decode colour (not alpha)."""
    a = np.asarray(image.convert("RGBA") if hasattr(image, "convert") else image)
    if a.dtype == np.uint8:
        a = a.astype(np.float32) / 255.0
    elif a.dtype == np.uint16:
        a = a.astype(np.float32) / 65535.0
    a = np.asarray(a, dtype=np.float32)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"texture {name!r}: not an image (shape {a.shape})")
    c = a.shape[2]
    rgba = np.ones(a.shape[:2] + (4,), dtype=np.float32)
    if c in (1, 2):
        rgba[:, :, :3] = a[:, :, :1]
        if c == 2:
            rgba[:, :, 3] = a[:, :, 1]
    else:
        rgba[:, :, : min(c, 4)] = a[:, :, : min(c, 4)]
    rgba = np.nan_to_num(np.clip(rgba, 0.0, 1.0), nan=0.0)
    if srgb:
        rgba[:, :, :3] = srgb_to_linear(rgba[:, :, :3])
    return Texture(np.ascontiguousarray(rgba), tuple(int(w) for w in wrap), name)


def downsample(level: np.ndarray) -> np.ndarray:
    """The next mip level: a 2x2 box filter; an odd last row or column is repeated."""
    h, w = level.shape[:2]
    nh, nw = max(h // 2, 1), max(w // 2, 1)
    ys = np.minimum(np.arange(nh)[:, None] * 2 + np.array([0, 1]), h - 1)  # (nh, 2)
    xs = np.minimum(np.arange(nw)[:, None] * 2 + np.array([0, 1]), w - 1)
    block = level[ys[:, :, None, None], xs[None, None, :, :]]  # (nh, 2, nw, 2, 4)
    return block.mean(axis=(1, 3), dtype=np.float64).astype(np.float32)


def mip_chain(pixels: np.ndarray) -> list[np.ndarray]:
    """Levels from the image down to 1x1 (at most MAX_LEVELS)."""
    levels = [pixels]
    while max(levels[-1].shape[:2]) > 1 and len(levels) < MAX_LEVELS:
        levels.append(downsample(levels[-1]))
    return levels


@dataclass
class TextureStore:
    """Every texture of a scene as the kernels read it (see the module docstring)."""

    texels: np.ndarray  # (N, 4) float16
    info: np.ndarray  # (textures, TEX_INFO_INTS) int32
    levels: list[list[np.ndarray]] = field(default_factory=list)  # float32, for references

    @property
    def count(self) -> int:
        return int(self.info.shape[0])


def build_store(textures) -> TextureStore:
    info = np.zeros((max(len(textures), 1), TEX_INFO_INTS), dtype=np.int32)
    chunks, offset, all_levels = [], 0, []
    for k, tex in enumerate(textures):
        levels = mip_chain(tex.pixels)
        all_levels.append(levels)
        info[k, 0:3] = (len(levels), tex.wrap[0], tex.wrap[1])
        h0, w0 = tex.pixels.shape[:2]
        info[k, 3] = np.float32(0.5 * math.log2(w0 * h0)).view(np.int32)
        for j, lv in enumerate(levels):
            info[k, 4 + 3 * j: 7 + 3 * j] = (offset, lv.shape[1], lv.shape[0])
            chunks.append(lv.reshape(-1, 4))
            offset += lv.shape[0] * lv.shape[1]
    if offset >= 2**31:
        raise ValueError("the textures hold more than 2^31 texels")
    texels = (np.concatenate(chunks) if chunks else np.zeros((1, 4), np.float32)).astype(np.float16)
    return TextureStore(np.ascontiguousarray(texels), info, all_levels)


# ---------------------------------------------------------------------------------------------
# Lookups (numpy references of kernels/texture.h)
# ---------------------------------------------------------------------------------------------
def wrap_index(i: np.ndarray, n: int, mode: int) -> np.ndarray:
    i = np.asarray(i, dtype=np.int64)
    if mode == CLAMP:
        return np.clip(i, 0, n - 1)
    if mode == MIRROR:
        m = np.mod(i, 2 * n)
        return np.where(m < n, m, 2 * n - 1 - m)
    return np.mod(i, n)


def bilinear(level: np.ndarray, u, v, wrap=(REPEAT, REPEAT)) -> np.ndarray:
    """Bilinear lookup of (H, W, 4) ``level`` at UVs (texel centres at (i + 0.5) / W)."""
    h, w = level.shape[:2]
    x = np.asarray(u, dtype=np.float64) * w - 0.5
    y = np.asarray(v, dtype=np.float64) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    xa, xb = wrap_index(x0, w, wrap[0]), wrap_index(x0 + 1, w, wrap[0])
    ya, yb = wrap_index(y0, h, wrap[1]), wrap_index(y0 + 1, h, wrap[1])
    top = level[ya, xa] * (1 - fx) + level[ya, xb] * fx
    bottom = level[yb, xa] * (1 - fx) + level[yb, xb] * fx
    return top * (1 - fy) + bottom * fy


def trilinear(levels: list[np.ndarray], u, v, lod, wrap=(REPEAT, REPEAT)) -> np.ndarray:
    """Bilinear in the two levels around ``lod`` (clamped to the chain), blended linearly."""
    lod = np.clip(np.asarray(lod, dtype=np.float64), 0.0, len(levels) - 1)
    l0 = np.floor(lod).astype(int)
    l1 = np.minimum(l0 + 1, len(levels) - 1)
    f = (lod - l0)[..., None]
    u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
    out = np.zeros(u.shape + (4,))
    for k in np.unique(np.concatenate([l0.ravel(), l1.ravel()])):
        a = bilinear(levels[k], u, v, wrap)
        out += np.where((l0 == k)[..., None], a * (1 - f), 0.0)
        out += np.where((l1 == k)[..., None], a * f, 0.0)
    return out


def triangle_lod_bias(triangles: np.ndarray, uvs: np.ndarray) -> np.ndarray:
    """(T,) ``0.5 log2(uv area / world area)`` of each triangle (0 where either is zero)."""
    t = np.asarray(triangles, dtype=np.float64)
    uv = np.asarray(uvs, dtype=np.float64)
    pa = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=-1)
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    ta = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    with np.errstate(all="ignore"):
        bias = 0.5 * np.log2(ta / pa)
    return np.where(np.isfinite(bias), bias, 0.0).astype(np.float32)


def cone_spread_angle(fov_y_deg: float, height: int) -> float:
    """Spread angle of a primary ray's cone: one pixel's angle at the image centre."""
    return math.atan(2.0 * math.tan(math.radians(fov_y_deg) / 2.0) / height)


def ray_cone_lod(bias, tex_size, distance, cos_theta, spread_angle) -> np.ndarray:
    """Mip level of a hit (RT Gems 20.3.4): ``bias`` from ``triangle_lod_bias``, ``tex_size``
    (width, height), ``distance`` along the ray, ``cos_theta`` = |n . r|."""
    width = 2.0 * np.asarray(distance, float) * math.tan(spread_angle / 2.0)
    w, h = tex_size
    return (np.asarray(bias, float) + 0.5 * math.log2(w * h) + np.log2(width)
            - np.log2(np.maximum(np.abs(cos_theta), 1e-6)))


# ---------------------------------------------------------------------------------------------
# Tangent frames
# ---------------------------------------------------------------------------------------------
def triangle_tangents(triangles: np.ndarray, uvs: np.ndarray) -> np.ndarray:
    """(T, 4) float32 per-triangle tangent ``dP/du`` (unit) and the handedness sign ``w``.

    UVs are glTF's (v down the image); a normal map's +Y points up the image, i.e. along
    ``-dP/dv``, so the bitangent is ``w * cross(N, T)`` with ``w`` the sign that makes it
    agree with ``-dP/dv`` (MikkTSpace's convention, which glTF uses; MikkTSpace averages the
    tangents of the faces around a vertex, this keeps one a face). A triangle whose UVs are
    degenerate gets an arbitrary frame perpendicular to its face normal."""
    t = np.asarray(triangles, dtype=np.float64)
    uv = np.asarray(uvs, dtype=np.float64)
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    d1, d2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    with np.errstate(all="ignore"):
        r = 1.0 / det
        dpdu = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * r[:, None]
        dpdv = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * r[:, None]
    n = np.cross(e1, e2)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-30)
    ok = np.isfinite(det) & (np.abs(det) > 1e-20) & np.all(np.isfinite(dpdu), axis=-1)
    ok &= np.linalg.norm(dpdu, axis=-1) > 1e-20
    # fallback: any unit vector perpendicular to n
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    fallback = np.cross(helper, n)
    tang = np.where(ok[:, None], np.nan_to_num(dpdu), fallback)
    tang /= np.maximum(np.linalg.norm(tang, axis=-1, keepdims=True), 1e-30)
    sign = np.sign(np.einsum("ij,ij->i", np.cross(n, tang), -np.nan_to_num(dpdv)))
    sign = np.where(ok & (sign != 0), sign, 1.0)
    return np.concatenate([tang, sign[:, None]], axis=1).astype(np.float32)


def perturb_normal(n, tangent, sign, texel_rgb, scale) -> np.ndarray:
    """glTF normal mapping: the texel (in [0, 1]) to [-1, 1], x and y times ``scale``, in
    the frame (T, B = sign * N x T, N) with T made perpendicular to the shading normal N."""
    n = np.asarray(n, float)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    t = np.asarray(tangent, float)
    t = t - n * np.sum(n * t, axis=-1, keepdims=True)
    t = t / np.linalg.norm(t, axis=-1, keepdims=True)
    b = np.asarray(sign, float)[..., None] * np.cross(n, t)
    m = np.asarray(texel_rgb, float) * 2.0 - 1.0
    out = t * (m[..., 0:1] * scale) + b * (m[..., 1:2] * scale) + n * m[..., 2:3]
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def corner_tangents(triangles: np.ndarray, normals: np.ndarray, uvs: np.ndarray) -> np.ndarray:
    """(T, 3, 4) float32 per-corner tangents, MikkTSpace's way as far as flat corner arrays
    allow: corners with the same position, normal, UV and handedness are one vertex, whose
    tangent is the sum of its faces' ``triangle_tangents`` weighted by the corner angle,
    normalised (a vertex whose sum cancels keeps its face's). ``w`` is the face's handedness.
    The kernel interpolates them across the triangle, so a normal-mapped curved surface shades
    smoothly instead of faceted."""
    t = np.asarray(triangles, dtype=np.float64)
    face = triangle_tangents(triangles, uvs).astype(np.float64)  # (T, 4)
    n_tri = len(t)
    # corner angles
    e_next = np.roll(t, -1, axis=1) - t
    e_prev = np.roll(t, 1, axis=1) - t
    cos = np.einsum("tcj,tcj->tc", e_next, e_prev) / np.maximum(
        np.linalg.norm(e_next, axis=-1) * np.linalg.norm(e_prev, axis=-1), 1e-30)
    angle = np.arccos(np.clip(cos, -1.0, 1.0))  # (T, 3)
    key = np.concatenate([
        np.asarray(triangles, np.float32).reshape(-1, 3), np.asarray(normals, np.float32).reshape(-1, 3),
        np.asarray(uvs, np.float32).reshape(-1, 2), np.repeat(face[:, 3:4], 3, axis=0).astype(np.float32),
    ], axis=1)
    _, group = np.unique(key.view(np.dtype((np.void, key.dtype.itemsize * key.shape[1]))),
                         return_inverse=True)
    group = group.ravel()
    acc = np.zeros((group.max() + 1 if len(group) else 0, 3))
    np.add.at(acc, group, np.repeat(face[:, :3], 3, axis=0) * angle.reshape(-1, 1))
    corner = acc[group]
    length = np.linalg.norm(corner, axis=-1, keepdims=True)
    own = np.repeat(face[:, :3], 3, axis=0)
    corner = np.where(length > 1e-12, corner / np.maximum(length, 1e-30), own)
    out = np.empty((n_tri, 3, 4), dtype=np.float32)
    out[..., :3] = corner.reshape(n_tri, 3, 3)
    out[..., 3] = face[:, 3:4]
    return out
