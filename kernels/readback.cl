/* readback.cl: output images made ready for the host on the home device.
 *
 * to_half: n float32 values -> n halves (round to nearest even, as numpy's float16
 * conversion: vstore_half_rte), so that a --half sequence reads back half the bytes and the
 * host converts nothing. Reads: src (n x float32, any planar image); writes: dst (n x half, in
 * a ushort buffer). Values beyond the half range become +-inf, NaN stays NaN (the images read
 * back hold neither: DESIGN.md "No NaN/Inf reaches an output" for the colour groups).
 */

__kernel void to_half(const uint n, __global const float *src, __global ushort *dst) {
    const uint i = get_global_id(0);
    if (i >= n) return;
    vstore_half_rte(src[i], i, (__global half *)dst);
}
