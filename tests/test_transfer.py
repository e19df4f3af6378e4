"""Shared Data copies (``ssr_cl.transfer``): a copy limited to a region is one command an image
and moves exactly the rows (or list elements) of its span; and the trace's raw commands."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pyopencl as cl
import pytest

from ssr_cl.graph.images import Port
from ssr_cl.trace import Trace
from ssr_cl.transfer import CopyLedger, Staging, span_bytes

W, H = 13, 11
PORTS = [Port("planes", 3, np.float16), Port("plane", 1, np.float32), Port("pair", 2, np.uint32),
         Port("list", 2, np.int32, per_segment=True)]


def _stage(device, fill):
    """A stand-in for a DeviceStage: its queue and one device buffer an image."""
    images = {}
    for p in PORTS:
        host = (np.arange(int(np.prod(p.shape(W, H)))) * 7 + 3).astype(p.dtype).reshape(p.shape(W, H))
        images[p.name] = cl.Buffer(device.context, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR,
                                   hostbuf=host if fill is None else np.full_like(host, fill))
    return SimpleNamespace(device=device, queue=device.queue, images=images)


def _read(stage, port):
    host = port.empty(W, H)
    cl.enqueue_copy(stage.queue, host, stage.images[port.name])
    return host


@pytest.mark.parametrize("span", [None, (0, H), (3, 8), (0, 1), (H - 1, H), (5, 5)])
def test_region_copy_is_one_command_an_image_and_moves_its_rows_only(device, span):
    src, dst = _stage(device, None), _stage(device, 9)
    staging = Staging(src, dst, PORTS, W, H)
    for port in PORTS:
        part = span
        if span is not None and port.per_segment:  # a list's span counts elements
            part = (span[0] * 4, span[1] * 4)
        downloads = staging.download(port.name, 0, None, part)
        empty = part is not None and part[1] <= part[0]
        assert len(downloads) == (0 if empty else 1), port.name
        uploads = staging.upload(port.name, 0, downloads, part)
        assert len(uploads) == len(downloads)
        if uploads:
            cl.wait_for_events(uploads)
        want, got = _read(src, port), _read(dst, port)
        expect = np.full_like(want, 9)
        if part is None:
            expect = want
        elif port.per_segment:
            expect[part[0]:part[1]] = want[part[0]:part[1]]
        else:
            expect[..., part[0]:part[1], :] = want[..., part[0]:part[1], :]
        np.testing.assert_array_equal(got, expect, err_msg=f"{port.name} {part}")
        if part is not None and not port.per_segment:
            assert span_bytes(port, W, H, part) == want[..., part[0]:part[1], :].nbytes


def test_trace_keeps_commands_raw_and_writes_them_as_slices():
    trace = Trace()
    trace.tracks["gpu device"] = 1
    trace.offsets["gpu device"] = 1_000
    trace.add_command("copies", "a copy", 5_000, 5_000, clock="gpu device", frame=3)
    trace.add_command("gpu device", "gbuffer", 2_000, 4_500, frame=3)
    trace.add_span("host", "write f.exr", 10_000, 12_000, frame=3)
    slices = trace.to_json()["traceEvents"]
    names = {s["args"]["name"]: s["tid"] for s in slices if s["ph"] == "M" and s["name"] == "thread_name"}
    got = [(s["name"], s["tid"], s["ts"], s["dur"], s["args"]) for s in slices if s["ph"] == "X"]
    assert got == [("gbuffer", names["gpu device"], 3.0, 2.5, {"frame": 3}),
                   ("a copy", names["copies"], 6.0, 0.001, {"frame": 3}),
                   ("write f.exr", names["host"], 10.0, 2.0, {"frame": 3})]


def test_copies_out_of_a_gpu_or_into_home_or_basic_are_ordered_on_the_host():
    """A bridge (a user event completed by a runtime callback, which needs the GIL) only
    where the host would otherwise wait out a CPU device's work: out of a CPU device into a
    second device that may wait on user events."""
    from ssr_cl.devices import DeviceInfo
    from ssr_cl.transfer import orders_on_host

    def info(name, kind, platform="Portable Computing Language"):
        return DeviceInfo("0:0", 0, platform, name, kind)

    gpu = info("NVIDIA H200", "gpu", "NVIDIA CUDA")
    pthread, basic = info("pthread-haswell-EPYC", "cpu"), info("basic-haswell-EPYC", "cpu")
    assert orders_on_host(gpu, pthread, into_home=False)  # out of a GPU
    assert orders_on_host(gpu, gpu, into_home=False)
    assert not orders_on_host(pthread, gpu, into_home=False)  # out of a CPU: a bridge
    assert not orders_on_host(pthread, pthread, into_home=False)
    assert orders_on_host(pthread, basic, into_home=False)  # PoCL issue 1177
    assert orders_on_host(pthread, gpu, into_home=True)


def test_the_ledger_keeps_recent_frames_and_forgets_a_sequence_that_started_again():
    """It forgets old frames once a frame, not once a copy; a lag-1 frame's count of the
    previous frame's upload is kept; a second sequence from frame 0 starts from nothing
    (before, a frame number seen in the first sequence added to that sequence's bytes)."""
    ledger = CopyLedger()
    for k in range(20):
        ledger.count(k, "download", "main", 100)
        if k:
            ledger.count(k - 1, "upload", "ssr", 10)  # lag 1: the previous frame's upload
    assert ledger.bytes_moved(19, "download", "main") == 100
    assert ledger.bytes_moved(18, "upload", "ssr") == 10
    assert ledger.bytes_moved(18, "download", "main") == 100  # counted before 19's: kept
    assert ledger.bytes_moved(19 - CopyLedger.KEEP_FRAMES - 1, "download", "main") == 0  # forgotten
    assert len(ledger.moved) <= 2 * (CopyLedger.KEEP_FRAMES + 1)
    ledger.count(0, "download", "main", 7)  # a new sequence
    ledger.count(1, "download", "main", 7)
    ledger.count(0, "upload", "ssr", 3)
    assert ledger.bytes_moved(1, "download", "main") == 7
    assert ledger.bytes_moved(0, "upload", "ssr") == 3
    assert ledger.bytes_moved(15, "download", "main") == 0
