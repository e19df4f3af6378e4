/* fill.cl: a buffer set to one repeated 32-bit word, for the images that a pass or a copy
 * leaves at their fill value (ssr_cl.fill: the SSR outputs outside the compacted segments, the
 * rows of a copy's destination that the copy does not carry).
 *
 * fill_words: words 0 .. n-1 of dst set to value; a work-item writes four consecutive words,
 * the last one the partial group (at most 3 words, a bounded loop). clEnqueueFillBuffer does
 * the same, but PoCL runs it as one command on one thread, and a 2-byte pattern a 2-byte
 * element at a time: 2.6 ms for the 7.4 MB of SSR output at 1280x720 on a 2-core EPYC with
 * Debian's PoCL 3.1, against 0.09 ms for this kernel (docs/architecture.md).
 */

__kernel void fill_words(__global uint *dst, const uint value, const uint n) {
    const uint i = 4u * (uint)get_global_id(0);
    if (i >= n) return;
    if (n - i >= 4u) {
        vstore4((uint4)(value), 0, dst + i);
        return;
    }
    for (uint k = i; k < n; ++k) dst[k] = value;
}
