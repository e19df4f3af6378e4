"""Measured limits of a device, beside which the kernel figures are read.

    python -m bench.limits [--quick] [--json OUT] [--device SPEC] [--mib 64]

- copies host <-> device (``enqueue_copy`` between a reused, touched numpy array and a device
  buffer: the Shared Data path) and device -> device, GB/s from profiling events;
- the kernels of ``kernels/bench_limits.cl`` (the suite's own): ``stream_copy`` (float4 read +
  write), ``stream_read`` (read, reduced), ``gather`` with random indices over the whole table
  and with a "local walk" (an index within +-64 of i: the access of a screen-space march).

Each figure: median of ``repeats`` after ``warmup`` (bench.common.profile_events). Bytes counted:
copies their size; stream_copy 2x the buffer; gather 4 bytes gathered + 4 index + 4 written per
work-item (``gather_payload_gb_s`` counts the 4 gathered bytes alone).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from bench.common import device_info, host_info, open_device, print_table, profile_events, write_json

ROOT = Path(__file__).resolve().parent.parent
SOURCE = ROOT / "kernels" / "bench_limits.cl"


def measure_limits(device, mib: int = 64, warmup: int = 2, repeats: int = 5) -> dict:
    """Every limit of one opened ``ssr_cl.devices.Device`` (module docstring)."""
    import pyopencl as cl

    ctx, q = device.context, device.queue
    n_bytes = mib << 20
    n_f4 = n_bytes // 16
    host = np.ones(n_bytes // 4, np.float32)  # touched once: no page faults in the timed copies
    back = np.zeros_like(host)
    a = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, n_bytes)
    b = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, n_bytes)
    out: dict = {"buffer_mib": mib, "device": device_info(device)}

    def gbs(timing, nbytes):
        return nbytes / (timing.median * 1e-3) / 1e9

    copies = {
        "host_to_device": lambda: cl.enqueue_copy(q, a, host, is_blocking=False),
        "device_to_host": lambda: cl.enqueue_copy(q, back, a, is_blocking=False),
        "device_to_device": lambda: cl.enqueue_copy(q, b, a, byte_count=n_bytes),
    }
    for name, fn in copies.items():
        t = profile_events(fn, warmup, repeats)
        out[name] = {"timing": t.as_dict(), "gb_s": gbs(t, n_bytes), "bytes": n_bytes}

    t0 = time.perf_counter()
    prog = cl.Program(ctx, SOURCE.read_text(encoding="utf-8")).build()
    out["build_s"] = time.perf_counter() - t0
    local = 64
    gsize = -(-n_f4 // local) * local
    k = prog.stream_copy
    k.set_args(a, b, np.int32(n_f4))
    t = profile_events(lambda: cl.enqueue_nd_range_kernel(q, k, (gsize,), (local,)), warmup, repeats)
    out["stream_copy"] = {"timing": t.as_dict(), "gb_s": gbs(t, 2 * n_bytes), "bytes": 2 * n_bytes}

    groups = 256 * max(1, int(device.info.cl_device.max_compute_units))
    red = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, groups * local * 4)
    k = prog.stream_read
    k.set_args(a, red, np.int32(n_f4))
    t = profile_events(lambda: cl.enqueue_nd_range_kernel(q, k, (groups * local,), (local,)), warmup, repeats)
    out["stream_read"] = {"timing": t.as_dict(), "gb_s": gbs(t, n_bytes), "bytes": n_bytes}

    n = n_bytes // 4 // 4  # a quarter of the table's floats gathered, so the index fits too
    rng = np.random.default_rng(1)
    patterns = {
        "gather_random": rng.integers(0, n_bytes // 4, n, dtype=np.int32),
        "gather_local": np.clip(np.arange(n, dtype=np.int64) + rng.integers(-64, 65, n), 0, n - 1).astype(np.int32),
    }
    dst = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, n * 4)
    k = prog.gather
    gsize = -(-n // local) * local
    for name, idx in patterns.items():
        ibuf = cl.Buffer(ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=idx)
        k.set_args(a, ibuf, dst, np.int32(n))
        t = profile_events(lambda: cl.enqueue_nd_range_kernel(q, k, (gsize,), (local,)), warmup, repeats)
        out[name] = {"timing": t.as_dict(), "gb_s": gbs(t, 12 * n), "gather_payload_gb_s": gbs(t, 4 * n),
                     "gathers_per_s": n / (t.median * 1e-3), "bytes": 12 * n}
        ibuf.release()
    return out


LIMIT_NAMES = ("host_to_device", "device_to_host", "device_to_device", "stream_copy", "stream_read",
               "gather_random", "gather_local")


def rows_of(limits: dict) -> list[dict]:
    return [{"limit": k, "ms": limits[k]["timing"]["median_ms"], "min_ms": limits[k]["timing"]["min_ms"],
             "MB": limits[k]["bytes"] / 1e6, "GB/s": limits[k]["gb_s"]} for k in LIMIT_NAMES if k in limits]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.limits", description=__doc__.splitlines()[0])
    ap.add_argument("--device", metavar="SPEC", help="P:D, a name substring, cpu... (default: first)")
    ap.add_argument("--mib", type=int, help="buffer size (default 64, 8 with --quick)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", metavar="OUT")
    args = ap.parse_args(argv)
    mib = args.mib or (8 if args.quick else 64)
    dev = open_device(args.device)
    lim = measure_limits(dev, mib, 1 if args.quick else 2, 3 if args.quick else 5)
    print(f"limits of {dev.info.label} ({lim['device']['platform_version']}), {mib} MiB buffers")
    print_table(rows_of(lim), ["limit", "ms", "min_ms", "MB", "GB/s"])
    if args.json:
        write_json(args.json, {"benchmark": "limits", "host": host_info(), "limits": lim})
    return 0


if __name__ == "__main__":
    sys.exit(main())
