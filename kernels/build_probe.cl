/* build_probe.cl: the smallest kernel, built once on each device that might get a role
 * (devices.build_problem): an OpenCL compiler that cannot build it cannot build any of ours.
 * PyPI's PoCL 3.0-rc2 (LLVM 14) fails so on CPUs its LLVM does not know (AMD Zen 5 reads as
 * "unknown target CPU 'generic'"). */
__kernel void build_probe(__global float *a) { a[get_global_id(0)] *= 2.0f; }
