/* bench_probe.cl: device-limit probes for bench/ssr.py (not used by the renderer).
 *
 * gather_probe: the bare loop of a screen-space march, to show what the device can do: each
 * work-item takes 8 consecutive pixels of a row (float8 lanes, as ssr_linear8), walks a
 * straight screen-space line of `steps` samples from each pixel (`step_px` pixels a step, in
 * a direction that varies smoothly over the screen; clamped to the screen by comparisons), gathers the depth
 * under each sample and counts the samples that are behind it. Every sample is one scattered
 * 4-byte read; the next sample's address depends only on the step, as in a real march, and
 * the result depends on every read, so nothing is optimised away. No builtins in the loop
 * (PoCL 3.0 from PyPI calls them out of line). Global size (ceil(width / 8), height); writes
 * one int a pixel (the count), so `steps` * width * height samples are taken.
 */

__kernel void gather_probe(const int width, const int height, const int steps,
                           const float step_px, __global const float *depth,
                           __global int *count) {
    const int xg = get_global_id(0), y = get_global_id(1);
    const int x0 = xg * 8;
    if (x0 >= width || y >= height) return;
    const int8 xs = (int8)(x0) + (int8)(0, 1, 2, 3, 4, 5, 6, 7);
    /* a direction that varies smoothly over the screen, as reflected rays of neighbours do:
     * up and outwards from the centre (a mirror floor), step_px pixels a step */
    const float8 fx = (convert_float8(xs) + 0.5f) * (2.0f / (float)width) - 1.0f;
    const float fy = ((float)y + 0.5f) * (1.0f / (float)height);
    const float8 len = step_px * rsqrt(fx * fx + (0.5f + fy) * (0.5f + fy));
    const float8 dx = fx * len, dy = -(0.5f + fy) * len;
    const float fw = (float)width - 0.5f, fh = (float)height - 0.5f;
    float8 px = convert_float8(xs) + 0.5f, py = (float8)((float)y + 0.5f);
    float8 z = (float8)(1.0f);
    int8 acc = (int8)(0);
    const int n = steps < 4096 ? steps : 4096;
    for (int s = 0; s < n; ++s) {
        px += dx;
        py += dy;
        px = px < 0.0f ? 0.0f : px;
        px = px > fw ? fw : px;
        py = py < 0.0f ? 0.0f : py;
        py = py > fh ? fh : py;
        z += 0.05f;
        float8 db = (float8)(
            depth[(int)py.s0 * width + (int)px.s0], depth[(int)py.s1 * width + (int)px.s1],
            depth[(int)py.s2 * width + (int)px.s2], depth[(int)py.s3 * width + (int)px.s3],
            depth[(int)py.s4 * width + (int)px.s4], depth[(int)py.s5 * width + (int)px.s5],
            depth[(int)py.s6 * width + (int)px.s6], depth[(int)py.s7 * width + (int)px.s7]);
        acc -= z >= db; /* -1 per lane when behind */
    }
    const int i0 = y * width + x0;
    if (x0 + 8 <= width) {
        vstore8(acc, 0, count + i0);
    } else {
        int a[8];
        vstore8(acc, 0, a);
        for (int k = 0; k < width - x0; ++k) count[i0 + k] = a[k];
    }
}
