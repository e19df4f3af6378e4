"""Numpy (float64) reference of the shading model in ``kernels/shading.h``, for tests.

Written from the textbook formulas, not translated from the kernel: the visibility term is
derived from Smith's Lambda (Heitz 2014, eq. 72 and 99: ``G2 = 1 / (1 + Lambda(v) + Lambda(l))``,
``V = G2 / (4 n.l n.v)``), where the kernel uses Filament's closed form; D uses the plain
``(n.h)^2 (alpha^2 - 1) + 1`` denominator.

Conventions (the same as the kernel's): ``alpha = max(roughness, MIN_ROUGHNESS)^2``; Lambert
diffuse ``base * (1 - metal) / pi`` not scaled by ``1 - F``; ``f0 = mix(0.04, base, metal)``;
point lights ``E = I / d^2``, spot lights that times ``spot_attenuation`` (KHR_lights_punctual's
smooth cone), directional ``E = I``; ambient ``env * base * (1 - metal) *
occlusion``; back faces are shaded with the normal flipped towards the viewer.
Every function broadcasts over leading axes; vectors have a trailing axis of 3.
"""

from __future__ import annotations

import numpy as np

MIN_ROUGHNESS = 0.02


def _dot(a, b):
    return np.sum(np.asarray(a, np.float64) * np.asarray(b, np.float64), axis=-1)


def _normalize(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def alpha_from_roughness(roughness):
    r = np.clip(np.asarray(roughness, np.float64), MIN_ROUGHNESS, 1.0)
    return r * r


def ggx_d(n_dot_h, alpha):
    """GGX / Trowbridge-Reitz normal distribution."""
    c = np.asarray(n_dot_h, np.float64)
    a2 = np.asarray(alpha, np.float64) ** 2
    return np.where(c >= 0, a2 / (np.pi * (c * c * (a2 - 1.0) + 1.0) ** 2), 0.0)


def smith_lambda(cos_theta, alpha):
    """Smith's Lambda of GGX: (-1 + sqrt(1 + alpha^2 tan^2(theta))) / 2."""
    c = np.asarray(cos_theta, np.float64)
    tan2 = (1.0 - c * c) / (c * c)
    return 0.5 * (-1.0 + np.sqrt(1.0 + np.asarray(alpha, np.float64) ** 2 * tan2))


def smith_g2_correlated(n_dot_v, n_dot_l, alpha):
    return 1.0 / (1.0 + smith_lambda(n_dot_v, alpha) + smith_lambda(n_dot_l, alpha))


def smith_v_correlated(n_dot_v, n_dot_l, alpha):
    """Visibility V = G2 / (4 n.l n.v)."""
    nv = np.asarray(n_dot_v, np.float64)
    nl = np.asarray(n_dot_l, np.float64)
    return smith_g2_correlated(nv, nl, alpha) / (4.0 * nl * nv)


def fresnel_schlick(f0, cos_theta):
    f0 = np.asarray(f0, np.float64)
    c = np.clip(np.asarray(cos_theta, np.float64), 0.0, 1.0)[..., None]
    return f0 + (1.0 - f0) * (1.0 - c) ** 5


def f0_metallic(base_color, metalness):
    m = np.asarray(metalness, np.float64)[..., None]
    return 0.04 * (1.0 - m) + np.asarray(base_color, np.float64) * m


def diffuse_lambert(base_color, metalness):
    """The Lambert BRDF value (not times the cosine)."""
    m = np.asarray(metalness, np.float64)[..., None]
    return np.asarray(base_color, np.float64) * (1.0 - m) / np.pi


def brdf(n, v, l, base_color, roughness, metalness):
    """f(v, l) (RGB) for unit n, v, l with n.v > 0 and n.l > 0."""
    alpha = alpha_from_roughness(roughness)
    h = _normalize(np.asarray(v, np.float64) + np.asarray(l, np.float64))
    nv, nl, nh, vh = _dot(n, v), _dot(n, l), _dot(n, h), _dot(v, h)
    spec = ggx_d(nh, alpha) * smith_v_correlated(nv, nl, alpha)
    f = fresnel_schlick(f0_metallic(base_color, metalness), vh)
    return diffuse_lambert(base_color, metalness) + f * spec[..., None]


def _light_fields(light):
    """(kind, position, direction, radiance, shadows, cone cosines (inner, outer) or None)."""
    if isinstance(light, np.ndarray):  # a packed row (ssr_cl.passes.lighting.pack_lights)
        kind = "directional" if light[0] > 0.5 else "point"
        cone = None
        if kind == "point" and light[11] != 0.0:  # a spot: scale s, offset o = -cos outer s
            c_out = -light[12] / light[11]
            cone = (c_out + 1.0 / light[11], c_out)
        return kind, light[1:4], light[4:7], light[7:10], bool(light[10] > 0.5), cone
    radiance = np.asarray(light.color, np.float64) * float(light.intensity)
    cone, kind = None, light.type
    if kind == "spot":
        kind = "point"
        cone = (np.cos(light.inner_cone), np.cos(light.outer_cone))
    return kind, light.position, light.direction, radiance, bool(getattr(light, "shadows", False)), cone


def spot_attenuation(axis, l, cone) -> np.ndarray:
    """KHR_lights_punctual's smooth cone: ((cd - cos outer) / (cos inner - cos outer))^2
    clamped to [0, 1], cd the cosine between the spot's axis and the direction from the
    light (-l); the denominator at least 1e-3."""
    c_in, c_out = cone
    cd = -_dot(np.broadcast_to(_normalize(np.asarray(axis, np.float64)), l.shape), l)
    a = np.clip((cd - c_out) / max(1e-3, c_in - c_out), 0.0, 1.0)
    return a * a


def shade(position, normal, view_dir, base_color, roughness, metalness, occlusion, lights,
          env_color, occluded=None):
    """Outgoing radiance towards the viewer (RGB), for (N,) points.

    ``lights``: Light-like objects or packed rows. ``occluded(origins, dirs, tmax) -> (N,) bool``
    is asked for each shadowing light (None: nothing is occluded); ``origins`` are the points
    themselves, the caller offsets them."""
    p = np.atleast_2d(np.asarray(position, np.float64))
    n = np.broadcast_to(_normalize(np.atleast_2d(normal)), p.shape)
    v = np.broadcast_to(_normalize(np.atleast_2d(view_dir)), p.shape)
    n = np.where((_dot(n, v) < 0)[..., None], -n, n)
    base = np.broadcast_to(np.asarray(base_color, np.float64), p.shape)
    rough = np.broadcast_to(np.asarray(roughness, np.float64), p.shape[:-1])
    metal = np.broadcast_to(np.asarray(metalness, np.float64), p.shape[:-1])
    occ = np.broadcast_to(np.asarray(occlusion, np.float64), p.shape[:-1])
    out = np.asarray(env_color, np.float64) * base * (1.0 - metal)[..., None] * occ[..., None]
    for light in lights:
        kind, lpos, ldir, radiance, shadows, cone = _light_fields(light)
        if kind == "point":
            to_light = np.asarray(lpos, np.float64) - p
            d2 = _dot(to_light, to_light)
            l = to_light / np.sqrt(d2)[..., None]
            e = np.asarray(radiance, np.float64) / d2[..., None]
            if cone is not None:
                e = e * spot_attenuation(ldir, l, cone)[..., None]
            tmax = np.sqrt(d2)
        else:
            l = np.broadcast_to(-_normalize(ldir), p.shape)
            e = np.broadcast_to(np.asarray(radiance, np.float64), p.shape)
            tmax = np.full(p.shape[:-1], np.inf)
        nl = _dot(n, l)
        lit = nl > 0
        nv = np.maximum(_dot(n, v), 1e-4)
        f = np.zeros_like(p)
        if lit.any():
            f[lit] = _brdf_grazing(n[lit], v[lit], l[lit], nv[lit], base[lit], rough[lit],
                                   metal[lit])
        contrib = f * e * np.maximum(nl, 0.0)[..., None]
        if shadows and occluded is not None:
            blocked = np.asarray(occluded(p, l, tmax), bool) & lit
            contrib[blocked] = 0.0
        out = out + contrib
    return out


def _brdf_grazing(n, v, l, nv, base_color, roughness, metalness):
    """``brdf`` with n.v replaced by the kernel's clamp max(n.v, 1e-4) in the V term."""
    alpha = alpha_from_roughness(roughness)
    h = _normalize(v + l)
    nl, nh, vh = _dot(n, l), _dot(n, h), _dot(v, h)
    spec = ggx_d(nh, alpha) * smith_v_correlated(nv, nl, alpha)
    f = fresnel_schlick(f0_metallic(base_color, metalness), vh)
    return diffuse_lambert(base_color, metalness) + f * spec[..., None]
