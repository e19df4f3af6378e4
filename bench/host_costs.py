"""What one OpenCL call costs the host through pyopencl, on one device: the price list of a frame.

    python -m bench.host_costs [--device SPEC] [--reps 400] [--quick] [--json OUT]

A frame of the hybrid schedule is about 30 commands and the host work around them; where the
kernels take a millisecond (a GPU), the host's share decides the period. Each figure is the
median over 5 batches of ``reps`` calls of the host time one call took (``time.perf_counter``),
with the queue drained between batches:

- ``kernel_enqueue``: ``enqueue_nd_range_kernel`` of a small kernel (2^18 work-items), arguments
  set before; ``set_args_and_enqueue``: ``set_args`` of its two arguments, then the enqueue;
- ``read_1mb`` / ``write_1mb``: a non-blocking copy of 1 MiB between a device buffer and pinned
  host memory (``ALLOC_HOST_PTR``, mapped), ``read_4kb`` and ``read_4kb_blocking`` likewise;
- ``wait_finished`` / ``status`` / ``profiling_pair``: ``wait_for_events`` on a finished event,
  its execution status, its start and end counters;
- ``user_event``: a ``UserEvent`` of a second context on the device, made and completed (what
  ``transfer.bridge`` makes for each cross-context gate);
- ``callback_after_wait``: from the return of ``wait`` on a kernel's event until a callback
  set on that event has run (median and 90th percentile of ``reps`` / 4 kernels);
- ``callback_while_busy``: from the enqueue of a kernel until its callback has run while the
  main thread spins in Python: a callback is Python, and needs the GIL, which a busy thread
  gives up at the interpreter's switch interval (``sys.getswitchinterval``, 5 ms by default).

On the H100 host (2026-12-23, ``docs/gpu.md``): 14.8 us an enqueue, 38-44 us a 1 MiB copy, and
a callback ~0.5 ms after its event, 5.7 ms while the main thread ran Python.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import threading
import time

SOURCE = "__kernel void bump(__global float *a, int n) { int i = get_global_id(0); if (i < n) a[i] += 1.0f; }"


def _per_call_us(fn, reps: int, drain) -> float:
    fn()
    drain()
    batches = []
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(reps):
            fn()
        batches.append((time.perf_counter() - start) / reps * 1e6)
        drain()
    return statistics.median(batches)


def measure(info, reps: int = 400) -> dict:
    import numpy as np
    import pyopencl as cl

    device = info.cl_device
    props = cl.command_queue_properties.PROFILING_ENABLE
    ctx = cl.Context([device])
    queue = cl.CommandQueue(ctx, properties=props)
    other = cl.Context([device])  # a bridge's user event lives in the destination's context
    kernel = cl.Program(ctx, SOURCE).build().bump
    n = 1 << 18
    buf = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, n * 4)
    pinned = cl.Buffer(ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.ALLOC_HOST_PTR, n * 4)
    host, _ = cl.enqueue_map_buffer(queue, pinned, cl.map_flags.READ | cl.map_flags.WRITE, 0, (n,), np.float32)
    small = host[:1024]
    kernel.set_args(buf, np.int32(n))
    drain = queue.finish
    launch = (n,), (256,)
    out = {}
    out["kernel_enqueue"] = _per_call_us(lambda: cl.enqueue_nd_range_kernel(queue, kernel, *launch), reps, drain)
    out["set_args_and_enqueue"] = _per_call_us(
        lambda: (kernel.set_args(buf, np.int32(n)), cl.enqueue_nd_range_kernel(queue, kernel, *launch)), reps, drain)
    out["read_1mb"] = _per_call_us(lambda: cl.enqueue_copy(queue, host, buf, is_blocking=False), reps, drain)
    out["write_1mb"] = _per_call_us(lambda: cl.enqueue_copy(queue, buf, host, is_blocking=False), reps, drain)
    out["read_4kb"] = _per_call_us(lambda: cl.enqueue_copy(queue, small, buf, is_blocking=False), reps, drain)
    out["read_4kb_blocking"] = _per_call_us(lambda: cl.enqueue_copy(queue, small, buf, is_blocking=True),
                                            max(1, reps // 2), drain)
    done = cl.enqueue_nd_range_kernel(queue, kernel, *launch)
    done.wait()
    status, start, end = (cl.event_info.COMMAND_EXECUTION_STATUS, cl.profiling_info.START, cl.profiling_info.END)
    out["wait_finished"] = _per_call_us(lambda: cl.wait_for_events([done]), reps, drain)
    out["status"] = _per_call_us(lambda: done.get_info(status), reps, drain)
    out["profiling_pair"] = _per_call_us(lambda: (done.get_profiling_info(start), done.get_profiling_info(end)),
                                         reps, drain)

    def user_event():
        u = cl.UserEvent(other)
        u.set_status(cl.command_execution_status.COMPLETE)

    out["user_event"] = _per_call_us(user_event, reps, drain)

    def after_wait() -> float:
        ev = cl.enqueue_nd_range_kernel(queue, kernel, *launch)
        ran = threading.Event()
        ev.set_callback(cl.command_execution_status.COMPLETE, lambda s: ran.set())
        ev.wait()
        t = time.perf_counter()
        ran.wait(1.0)
        return (time.perf_counter() - t) * 1e6

    def while_busy() -> float:
        ran = threading.Event()
        stamp = [0.0]
        t = time.perf_counter()
        ev = cl.enqueue_nd_range_kernel(queue, kernel, *launch)
        ev.set_callback(cl.command_execution_status.COMPLETE,
                        lambda s: (stamp.__setitem__(0, time.perf_counter()), ran.set()))
        spins = 0
        while not ran.is_set() and time.perf_counter() - t < 0.05:  # Python, holding the GIL
            spins += 1
        ev.wait()
        ran.wait(1.0)
        return (stamp[0] - t) * 1e6

    count = max(4, reps // 4)
    lat = sorted(after_wait() for _ in range(count))
    out["callback_after_wait"] = statistics.median(lat)
    out["callback_after_wait_p90"] = lat[int(0.9 * (len(lat) - 1))]
    busy = [while_busy() for _ in range(max(4, count // 2))]
    out["callback_while_busy"] = statistics.median(busy)
    queue.finish()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.host_costs", description=__doc__.splitlines()[0])
    ap.add_argument("--device", metavar="SPEC", help="P:D, a name substring, gpu, cpu... (default: the first)")
    ap.add_argument("--reps", type=int, default=400)
    ap.add_argument("--quick", action="store_true", help="20 calls a batch (CI)")
    ap.add_argument("--json", metavar="OUT")
    a = ap.parse_args(argv)
    if a.reps < 1:
        ap.error("--reps >= 1")
    from ssr_cl.devices import list_devices

    infos = list_devices()
    if not infos:
        raise SystemExit("bench.host_costs: no OpenCL device")
    from bench.common import pick_device

    info = pick_device(a.device, infos)
    costs = measure(info, 20 if a.quick else a.reps)
    print(f"host cost a call on {info.label} ({info.cl_device.platform.version.strip()}), us:")
    for name, us in costs.items():
        print(f"  {name:<26} {us:10.2f}")
    if a.json:
        from bench.common import host_info, write_json

        write_json(a.json, {"benchmark": "host_costs", "host": host_info(), "device": info.label,
                            "switch_interval_s": sys.getswitchinterval(), "costs_us": costs})
    return 0


if __name__ == "__main__":
    sys.exit(main())
