/* A kernel with two uninitialised reads on purpose, for tests/test_oclgrind.py: the check of
 * Oclgrind's uninitialised-value plugin must report both, so that it cannot go blind again
 * (at the default build, the optimiser folds both reads into constants and the plugin
 * reports nothing).
 *
 * private_out[i]: `v` is written only where in[i] > 0.5 (half of the items read it unset);
 * local_out[i]: `tile[0]` of the work-group's __local array is never written.
 */
__kernel void inject(__global float *private_out, __global float *local_out, __global const float *in,
                     int n) {
    int i = get_global_id(0);
    __local float tile[8];
    float v;
    if (i >= n) return;
    if (in[i] > 0.5f) v = in[i];
    if (get_local_id(0) == 0) tile[1] = in[0];
    barrier(CLK_LOCAL_MEM_FENCE);
    private_out[i] = v;       /* INJECT_PRIVATE */
    local_out[i] = tile[0];   /* INJECT_LOCAL */
}
