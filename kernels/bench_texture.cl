/* bench_texture.cl: texture lookups from the buffer store against OpenCL images, for
 * bench/textures.py (not used by the renderer).
 *
 * Each work-item (x, y) of a width x height grid looks up one bilinear sample at
 * uv = ((x + 0.5) / width, (y + 0.5) / height) * scale + offset of a texture:
 *   tex_buffer: tex_bilinear of kernels/texture.h (RGBA float16 buffer, wrap repeat by index);
 *   tex_image:  read_imagef of an RGBA half-float image2d_t with a repeat, linear-filter sampler.
 * scale > 1 minifies (neighbouring work-items read texels `scale` apart), < 1 magnifies.
 * Writes the sample (float4 a work-item), so nothing is optimised away.
 */
#include "texture.h"

__kernel void tex_buffer(__global const half *texels, __global const int *tex_info,
                         const int width, const int height, const float scale,
                         const float offset, __global float4 *out) {
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= width || y >= height) return;
    float u = ((float)x + 0.5f) / (float)width * scale + offset;
    float v = ((float)y + 0.5f) / (float)height * scale + offset;
    out[y * width + x] = tex_bilinear(texels, tex_info, 0, u, v);
}

__constant sampler_t LINEAR_REPEAT = CLK_NORMALIZED_COORDS_TRUE | CLK_ADDRESS_REPEAT | CLK_FILTER_LINEAR;

__kernel void tex_image(__read_only image2d_t image, const int width, const int height,
                        const float scale, const float offset, __global float4 *out) {
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= width || y >= height) return;
    float u = ((float)x + 0.5f) / (float)width * scale + offset;
    float v = ((float)y + 0.5f) / (float)height * scale + offset;
    out[y * width + x] = read_imagef(image, LINEAR_REPEAT, (float2)(u, v));
}
