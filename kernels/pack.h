/* pack.h: what the SSR input pack makes of one pixel's G-buffer values (kernels/pack.cl, and
 * the lighting pass's tail with -DLIGHT_PACK=1: kernels/lighting.cl), over the lanes of
 * lanes.h (-DLANES_WIDTH=8, the default, or 1). The functions take the values as read from the
 * G-buffer, unsanitised, and give the bits that the ssr_* planes store (docs in pack.cl).
 */
#ifndef SSR_CL_PACK_H
#define SSR_CL_PACK_H

#include "lanes.h"

#define PACK_HALF_MAX 65504.0f

/* Octahedral code of the normals (nx, ny, nz) (finite, L1 norm l1 > 0) as half bits (hx, hy),
 * the best of the 4 half codes around the float code (Cigolle et al. 2014, "precise"
 * encoding): each coordinate's magnitude truncated to half and one half ulp above it; the
 * candidate whose decoded vector m makes the smallest angle with n wins (first one on a tie).
 * The angle is compared through sin^2 = |m x n|^2 / (|m|^2 |n|^2), cross-multiplied: the
 * cosine of angles ~1e-4 rad rounds to 1 in float32 and cannot tell the candidates apart,
 * the cross product can. Plain rounding to nearest gives up to ~1.03e-3 rad, this ~6.9e-4. */
LANES_INLINE void pack_oct_encode_half(lanef nx, lanef ny, lanef nz, lanef l1, laneu *hx,
                                       laneu *hy) {
    /* oct_encode (common.h), then clamped to [-1, 1] */
    lanef px = nx / l1, py = ny / l1, pz = nz / l1;
    lanef fx = (1.0f - lanes_abs(py)) * (px >= 0.0f ? (lanef)(1.0f) : (lanef)(-1.0f));
    lanef fy = (1.0f - lanes_abs(px)) * (py >= 0.0f ? (lanef)(1.0f) : (lanef)(-1.0f));
    lanef ex = nz < 0.0f ? fx : px, ey = nz < 0.0f ? fy : py;
    ex = ex > 1.0f ? 1.0f : ex < -1.0f ? -1.0f : ex;
    ey = ey > 1.0f ? 1.0f : ey < -1.0f ? -1.0f : ey;
    /* the brackets, as half bits of the magnitudes: lo and lo + 1 (the next half up) */
    laneu bx = lanes_half_trunc_abs(ex), by = lanes_half_trunc_abs(ey);
    lanef sx = ex < 0.0f ? (lanef)(-1.0f) : (lanef)(1.0f);
    lanef sy = ey < 0.0f ? (lanef)(-1.0f) : (lanef)(1.0f);
    lanef cx0 = sx * lanes_half_to_float(bx), cx1 = sx * lanes_half_to_float(bx + 1u);
    lanef cy0 = sy * lanes_half_to_float(by), cy1 = sy * lanes_half_to_float(by + 1u);
    lanei x1_ok = bx < 0x3c00u, y1_ok = by < 0x3c00u; /* one ulp above stays <= 1 */

    lanef best_x, best_l; /* |m x n|^2 and |m|^2 of the best so far */
    laneu best_hx = bx, best_hy = by;
#define PACK_CANDIDATE(CX, CY, HX, HY, OK)                                                    \
    {                                                                                         \
        /* oct_decode (common.h) without its normalisation */                                 \
        lanef mz = 1.0f - lanes_abs(CX) - lanes_abs(CY);                                     \
        lanef t = mz < 0.0f ? -mz : 0.0f;                                                    \
        lanef mx = CX >= 0.0f ? CX - t : CX + t;                                             \
        lanef my = CY >= 0.0f ? CY - t : CY + t;                                             \
        lanef qx = my * pz - mz * py, qy = mz * px - mx * pz, qz = mx * py - my * px;        \
        lanef cr = qx * qx + qy * qy + qz * qz, ln = mx * mx + my * my + mz * mz;            \
        lanei better = (OK) & (cr * best_l < best_x * ln);                                     \
        best_x = better ? cr : best_x;                                                        \
        best_l = better ? ln : best_l;                                                        \
        best_hx = better ? (HX) : best_hx;                                                    \
        best_hy = better ? (HY) : best_hy;                                                    \
    }
    {   /* the first candidate is always valid: it sets the best */
        lanef mz = 1.0f - lanes_abs(cx0) - lanes_abs(cy0);
        lanef t = mz < 0.0f ? -mz : 0.0f;
        lanef mx = cx0 >= 0.0f ? cx0 - t : cx0 + t;
        lanef my = cy0 >= 0.0f ? cy0 - t : cy0 + t;
        lanef qx = my * pz - mz * py, qy = mz * px - mx * pz, qz = mx * py - my * px;
        best_x = qx * qx + qy * qy + qz * qz;
        best_l = mx * mx + my * my + mz * mz;
    }
    PACK_CANDIDATE(cx1, cy0, bx + 1u, by, x1_ok)
    PACK_CANDIDATE(cx0, cy1, bx, by + 1u, y1_ok)
    PACK_CANDIDATE(cx1, cy1, bx + 1u, by + 1u, x1_ok & y1_ok)
#undef PACK_CANDIDATE
    *hx = best_hx | (ex < 0.0f ? (laneu)(0x8000u) : (laneu)(0u));
    *hy = best_hy | (ey < 0.0f ? (laneu)(0x8000u) : (laneu)(0u));
}

/* ssr_depth: NaN, zero or negative depth -> +inf */
LANES_INLINE lanef pack_depth(lanef d) { return d > 0.0f ? d : INFINITY; /* NaN compares false */ }

/* ssr_normal: the octahedral code (hx, hy) of the normal (nx, ny, nz); a zero or non-finite
 * normal -> (0, 0) */
LANES_INLINE void pack_normal(lanef nx, lanef ny, lanef nz, laneu *hx, laneu *hy) {
    lanef l1 = lanes_abs(nx) + lanes_abs(ny) + lanes_abs(nz);
    lanei ok = (l1 > 0.0f) & (l1 < INFINITY); /* NaN compares false */
    nx = ok ? nx : 0.0f;
    ny = ok ? ny : 0.0f;
    nz = ok ? nz : 1.0f;
    l1 = ok ? l1 : 1.0f;
    pack_oct_encode_half(nx, ny, nz, l1, hx, hy);
    *hx = ok ? *hx : 0u;
    *hy = ok ? *hy : 0u;
}

/* roughness and metalness clamped to [0, 1]; NaN roughness -> 1 (never reflects), NaN metalness -> 0 */
LANES_INLINE lanef pack_roughness(lanef r) { return r != r ? 1.0f : r < 0.0f ? 0.0f : r > 1.0f ? 1.0f : r; }
LANES_INLINE lanef pack_metalness(lanef m) { return m != m ? 0.0f : m < 0.0f ? 0.0f : m > 1.0f ? 1.0f : m; }

/* ssr_color: a colour channel clamped to the finite half range, NaN -> 0, as half bits */
LANES_INLINE laneu pack_color(lanef v) {
    v = v != v ? 0.0f : v < -PACK_HALF_MAX ? -PACK_HALF_MAX : v > PACK_HALF_MAX ? PACK_HALF_MAX : v;
    return lanes_float_to_half(v);
}

/* ssr_f0: Fresnel f0 = mix(0.04, albedo, metalness) of an albedo channel (clamped to [0, 1],
 * NaN -> 0) and the packed (clamped) metalness, as half bits */
LANES_INLINE laneu pack_f0(lanef albedo, lanef metal) {
    lanef b = albedo != albedo ? 0.0f : albedo < 0.0f ? 0.0f : albedo > 1.0f ? 1.0f : albedo;
    return lanes_float_to_half(0.04f + (b - 0.04f) * metal);
}

#endif
