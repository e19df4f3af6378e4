/* common.h: math shared by every ssr-cl kernel.
 *
 * - struct Camera, mirrored on the host by ssr_cl.camera.CAMERA_DTYPE (row-major 4x4 matrices
 *   acting on column vectors; view space looks down -Z; depth = -z_view);
 * - pixel <-> ray <-> view-space conversions (pixel centres at x + 0.5, row 0 at the top);
 * - planar image indexing: channel c of pixel i of an image of npix pixels is at c*npix + i;
 * - octahedral normal encoding, Schlick's Fresnel, luminance.
 *
 * PoCL 3.0 from PyPI calls builtins such as sqrt/dot/normalize out of line, which stops its
 * vectoriser; hot paths here use plain arithmetic where it costs nothing in clarity.
 */
#ifndef SSR_CL_COMMON_H
#define SSR_CL_COMMON_H

typedef struct {
    float world_to_view[16];
    float view_to_world[16];
    float view_to_clip[16];
    float clip_to_view[16];
    float position[4];
    float width, height, near_plane, far_plane;
    float tan_half_fov_y, aspect, pad0, pad1;
} Camera;

#define PLANE(buf, c, i, npix) ((buf)[(c) * (npix) + (i)])

/* p' = M p for a point (w = 1), and the rotation part for a direction. */
inline float3 mat4_point(__constant const float *m, float3 p) {
    return (float3)(m[0] * p.x + m[1] * p.y + m[2] * p.z + m[3],
                    m[4] * p.x + m[5] * p.y + m[6] * p.z + m[7],
                    m[8] * p.x + m[9] * p.y + m[10] * p.z + m[11]);
}

inline float3 mat4_dir(__constant const float *m, float3 d) {
    return (float3)(m[0] * d.x + m[1] * d.y + m[2] * d.z,
                    m[4] * d.x + m[5] * d.y + m[6] * d.z,
                    m[8] * d.x + m[9] * d.y + m[10] * d.z);
}

/* View-space direction through the centre of pixel (x, y), scaled to z = -1, so that the
 * ray parameter t equals view-axis depth. */
inline float3 pixel_view_dir(__constant const Camera *cam, float px, float py) {
    float ndc_x = 2.0f * px / cam->width - 1.0f;
    float ndc_y = 1.0f - 2.0f * py / cam->height;
    return (float3)(ndc_x * cam->tan_half_fov_y * cam->aspect, ndc_y * cam->tan_half_fov_y, -1.0f);
}

/* View-space position of the surface seen at pixel (x, y) with view-axis depth `depth`:
 * the inverse of the projection, without a matrix (depth is linear here). */
inline float3 reconstruct_view_pos(__constant const Camera *cam, int x, int y, float depth) {
    return pixel_view_dir(cam, (float)x + 0.5f, (float)y + 0.5f) * depth;
}

/* Continuous pixel coordinates (x right, y down, pixel centres at +0.5) of a view-space
 * point in front of the camera (z < 0). */
inline float2 view_to_pixel(__constant const Camera *cam, float3 p) {
    float inv_depth = 1.0f / (-p.z);
    float ndc_x = p.x * inv_depth / (cam->tan_half_fov_y * cam->aspect);
    float ndc_y = p.y * inv_depth / cam->tan_half_fov_y;
    return (float2)((ndc_x + 1.0f) * 0.5f * cam->width, (1.0f - ndc_y) * 0.5f * cam->height);
}

/* Octahedral encoding of a unit vector into [-1, 1]^2 (Cigolle et al., JCGT 2014). */
inline float2 oct_encode(float3 n) {
    float l1 = fabs(n.x) + fabs(n.y) + fabs(n.z);
    float2 p = (float2)(n.x, n.y) / l1;
    if (n.z < 0.0f) {
        float2 s = (float2)(p.x >= 0.0f ? 1.0f : -1.0f, p.y >= 0.0f ? 1.0f : -1.0f);
        p = (1.0f - fabs((float2)(p.y, p.x))) * s;
    }
    return p;
}

inline float3 oct_decode(float2 e) {
    float3 n = (float3)(e.x, e.y, 1.0f - fabs(e.x) - fabs(e.y));
    float t = fmax(-n.z, 0.0f);
    n.x += n.x >= 0.0f ? -t : t;
    n.y += n.y >= 0.0f ? -t : t;
    return normalize(n);
}

/* Schlick's approximation of the Fresnel reflectance. */
inline float3 fresnel_schlick(float3 f0, float cos_theta) {
    float m = clamp(1.0f - cos_theta, 0.0f, 1.0f);
    float m2 = m * m;
    return f0 + (1.0f - f0) * (m2 * m2 * m);
}

/* Specular reflectance at normal incidence of a metallic-roughness material (glTF). */
inline float3 f0_metallic(float3 base_color, float metalness) {
    return mix((float3)(0.04f), base_color, metalness);
}

inline float luminance(float3 c) { return 0.2126f * c.x + 0.7152f * c.y + 0.0722f * c.z; }

/* A finite float or `fallback`: keeps NaN and Inf of bad inputs out of outputs. */
inline float finite_or(float v, float fallback) { return isfinite(v) ? v : fallback; }

/* A colour as the SSR pass shows it from a half plane: NaN -> 0 first (clamp of NaN is not
 * defined), then Inf -> +-65504; selects, not isnan and clamp (PyPI's PoCL calls those out of
 * line). The colour pyramid's level 0 (hiz.cl mips_*, ssr.cl ssr_color_texel). */
inline float3 colour_half_range(float3 c) {
    c = c != c ? (float3)(0.0f) : c;
    return c < -65504.0f ? (float3)(-65504.0f) : c > 65504.0f ? (float3)(65504.0f) : c;
}

#endif
