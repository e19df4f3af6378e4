/* lanes.h: 8 consecutive pixels of a row in the lanes of one work-item (float8 / uint8 / int8),
 * for the kernels that PoCL does not vectorise across work-items (DESIGN.md), and half <-> float
 * conversions in integer arithmetic on those lanes.
 *
 * The conversions are written over `lanef` / `laneu` / `lanei`: float8 / uint8 / int8 by
 * default, float / uint / int with -DLANES_WIDTH=1 (the lighting pass's scalar build, GPU
 * devices, packs its pixel with them: kernels/pack.h). The loads, stores and lanes_any are
 * for 8 lanes only.
 *
 * Plain arithmetic and bit operations only: PoCL 3.0 from PyPI calls builtins (vload_half,
 * vstore_half_rte, fabs, clamp, select, convert_*...) out of line, which stops vectorisation.
 * Masks are vector comparison results (-1 / 0), combined with & | and tested with ?:.
 * F16C's conversions (clang's __builtin_ia32_vcvtps2ph256, __builtin_convertvector on `half`
 * vectors) were measured: float -> half made the separate pack 0.88x and the frame's lighting
 * with the pack in its tail no faster; LLVM 14/15 split half -> float into 8 scalar conversions
 * (hiz and mips 1.4-2.1x slower). Not kept.
 * Used by pack.cl and compact.cl (kernels/ssr.cl keeps its own scalar/float8 copies).
 */
#ifndef SSR_CL_LANES_H
#define SSR_CL_LANES_H

#ifndef LANES_WIDTH
#define LANES_WIDTH 8
#endif
#if LANES_WIDTH == 8
typedef float8 lanef;
typedef uint8 laneu;
typedef int8 lanei; /* comparisons give -1 / 0 a lane */
#define LANES_AS_F as_float8
#define LANES_AS_U as_uint8
#elif LANES_WIDTH == 1
typedef float lanef;
typedef uint laneu;
typedef int lanei; /* comparisons give 1 / 0 */
#define LANES_AS_F as_float
#define LANES_AS_U as_uint
#else
#error "LANES_WIDTH must be 1 or 8"
#endif

#if defined(__clang__) || defined(__GNUC__)
#define LANES_INLINE inline __attribute__((always_inline))
#else
#define LANES_INLINE inline
#endif

/* The 8 elements p[0..7]: a float8 / ushort8 ... constructor list. LANES_LOADN repeats
 * element m (the last pixel in the image) in the lanes past it, so that no read leaves the
 * row; those lanes are masked off by the caller. */
#define LANES_LOAD8(p) ((p)[0], (p)[1], (p)[2], (p)[3], (p)[4], (p)[5], (p)[6], (p)[7])
#define LANES_LOADN(p, m)                                                                     \
    ((p)[0], (p)[1 < (m) ? 1 : (m)], (p)[2 < (m) ? 2 : (m)], (p)[3 < (m) ? 3 : (m)],          \
     (p)[4 < (m) ? 4 : (m)], (p)[5 < (m) ? 5 : (m)], (p)[6 < (m) ? 6 : (m)], (p)[7 < (m) ? 7 : (m)])
/* 8 consecutive pixels (float8 or int8 / uint8 of whatever a plane holds), or the first nl of
 * them (a row's last, partial group of pixels). T is the element type of the plane. */
#define LANES_LOAD(V, p, nl) ((nl) == 8 ? (V)LANES_LOAD8(p) : (V)LANES_LOADN(p, (nl) - 1))
#define LANES_STORE(T, p, v, nl)                                                              \
    do {                                                                                      \
        if ((nl) == 8) {                                                                      \
            (p)[0] = (T)(v).s0; (p)[1] = (T)(v).s1; (p)[2] = (T)(v).s2; (p)[3] = (T)(v).s3;   \
            (p)[4] = (T)(v).s4; (p)[5] = (T)(v).s5; (p)[6] = (T)(v).s6; (p)[7] = (T)(v).s7;   \
        } else {                                                                              \
            if ((nl) > 0) (p)[0] = (T)(v).s0;                                                 \
            if ((nl) > 1) (p)[1] = (T)(v).s1;                                                 \
            if ((nl) > 2) (p)[2] = (T)(v).s2;                                                 \
            if ((nl) > 3) (p)[3] = (T)(v).s3;                                                 \
            if ((nl) > 4) (p)[4] = (T)(v).s4;                                                 \
            if ((nl) > 5) (p)[5] = (T)(v).s5;                                                 \
            if ((nl) > 6) (p)[6] = (T)(v).s6;                                                 \
        }                                                                                     \
    } while (0)

LANES_INLINE lanef lanes_abs(lanef x) { return LANES_AS_F(LANES_AS_U(x) & 0x7fffffffu); }

/* Half bits (low 16 bits of each lane) to float, exactly: normals, subnormals, Inf, NaN. */
LANES_INLINE lanef lanes_half_to_float(laneu h) {
    laneu em = h & 0x7fffu;
    laneu o = (em << 13) + (uint)((127 - 15) << 23);
    laneu e = em & 0x7c00u;
    o = e == 0x7c00u ? o + (uint)((128 - 16) << 23) : o;
    lanef sub = LANES_AS_F(o + (uint)(1 << 23)) - LANES_AS_F((laneu)(113u << 23)); /* m * 2^-24 */
    lanef f = e == 0u ? sub : LANES_AS_F(o);
    return LANES_AS_F(LANES_AS_U(f) | ((h & 0x8000u) << 16));
}

/* Float to half bits, rounded to nearest even (what vstore_half_rte and numpy's float16 do),
 * for |v| <= 65504 and no NaN (the callers clamp first); the sign is kept (-0 -> 0x8000).
 * F. Giesen's float_to_half_fast3_rtne: below 2^-14 the FPU rounds v + 0.5 to a multiple of
 * 2^-24 (the half subnormal spacing); above, the 13 dropped mantissa bits are rounded by
 * adding 0xfff plus the lowest kept bit. */
LANES_INLINE laneu lanes_float_to_half(lanef v) {
    laneu f = LANES_AS_U(v);
    laneu sign = (f >> 16) & 0x8000u;
    f &= 0x7fffffffu;
    laneu sub = LANES_AS_U(LANES_AS_F(f) + 0.5f) - (126u << 23);
    laneu nrm = (f + ((uint)(15 - 127) << 23) + 0xfffu + ((f >> 13) & 1u)) >> 13;
    return (f < (113u << 23) ? sub : nrm) | sign;
}

/* |v| (0 <= |v| <= 65504) rounded towards zero to half: its bits. Normal halves keep the top
 * 10 mantissa bits; below 2^-14 the half is subnormal, its mantissa floor(|v| * 2^24) = the
 * float's 24-bit significand shifted right by 126 - exponent (clamped to 31: 0 for the tiny). */
LANES_INLINE laneu lanes_half_trunc_abs(lanef v) {
    laneu b = LANES_AS_U(v) & 0x7fffffffu;
    laneu nrm = (b >> 13) - (112u << 10);
    laneu sh = 126u - (b >> 23);
    sh = sh > 31u ? (laneu)(31u) : sh;
    laneu sub = ((b & 0x7fffffu) | 0x800000u) >> sh;
    return b < (113u << 23) ? sub : nrm;
}

#if LANES_WIDTH == 8
/* Any lane of a mask set. */
LANES_INLINE int lanes_any(int8 m) {
    int4 a = m.lo | m.hi;
    int2 b = a.lo | a.hi;
    return (b.x | b.y) != 0;
}
#endif

#endif
