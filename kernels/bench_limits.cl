/* bench_limits.cl: the benchmark suite's own kernels for the memory limits of a device
 * (bench/limits.py), not part of any frame.
 *
 *   stream_copy   dst[i] = src[i] (float4): the streaming bandwidth, read + write;
 *   stream_read   sum of src[i] over a grid-stride loop, one float per work-item written: the
 *                 read bandwidth (what a pass that reads many planes and writes few is near);
 *   gather        dst[i] = table[idx[i]]: the gather bandwidth of the index pattern the host
 *                 built (random over the whole table, or a short random walk around i, the
 *                 access of a screen-space ray march), 4 bytes gathered per work-item.
 * Every kernel guards its global id against n.
 */

__kernel void stream_copy(__global const float4 *src, __global float4 *dst, const int n) {
    const int i = get_global_id(0);
    if (i < n) dst[i] = src[i];
}

__kernel void stream_read(__global const float4 *src, __global float *out, const int n) {
    const int gid = get_global_id(0), stride = get_global_size(0);
    float4 acc = (float4)(0.0f);
    for (int i = gid; i < n; i += stride) acc += src[i];
    out[gid] = acc.x + acc.y + acc.z + acc.w;
}

__kernel void gather(__global const float *table, __global const int *idx, __global float *dst,
                     const int n) {
    const int i = get_global_id(0);
    if (i < n) dst[i] = table[idx[i]];
}
