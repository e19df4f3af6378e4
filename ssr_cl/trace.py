"""Chrome/Perfetto trace of a run: one track per device, one for copies, on one clock.

OpenCL profiling counters are per device. Each device gets an offset to the host's
``time.perf_counter_ns`` clock from a calibration marker (``clock_offset_ns``): the smallest
gap of a few tries, so two devices' slices line up to within the host's wait latency
(tens of microseconds on PoCL). The file opens in https://ui.perfetto.dev or chrome://tracing.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field

import pyopencl as cl


def clock_offset_ns(queue: cl.CommandQueue, tries: int = 5) -> int:
    """host_ns - device_ns for ``queue``'s device, estimated from marker completions."""
    best = None
    for _ in range(tries):
        ev = cl.enqueue_marker(queue)
        ev.wait()
        host = time.perf_counter_ns()
        offset = host - ev.profile.end
        best = offset if best is None else min(best, offset)
    return int(best)


@dataclass
class Trace:
    """Slices of device commands and host spans, written as Chrome trace JSON.

    Device commands are kept raw, (tid, name, start, end, clock offset, args), and made into
    slice dictionaries only when the trace is read (``slices``, ``to_json``): a frame adds
    tens of them, and most runs never write a trace. ``record = False`` keeps nothing (a
    sequence rendered without ``--trace``: the trace would grow by ~30 slices a frame, ~10 kB,
    for as long as the sequence runs); the tracks and clock offsets are still kept."""

    record: bool = True
    tracks: dict[str, int] = field(default_factory=dict)  # track name -> tid
    offsets: dict[str, int] = field(default_factory=dict)  # device track -> clock offset
    spans: list[dict] = field(default_factory=list)  # host spans, as slices
    events: list[tuple] = field(default_factory=list)  # device commands, raw

    def add_device(self, track: str, queue: cl.CommandQueue) -> None:
        self.tracks.setdefault(track, len(self.tracks) + 1)
        self.offsets[track] = clock_offset_ns(queue)

    def add_event(self, track: str, name: str, event: cl.Event, clock: str | None = None, **args) -> None:
        """A finished OpenCL command as a slice on ``track``, timed on ``clock``'s device."""
        from ssr_cl.stage import event_span_ns

        self.add_command(track, name, *event_span_ns(event), clock=clock, **args)

    def add_command(self, track: str, name: str, start_ns: int, end_ns: int, clock: str | None = None,
                    **args) -> None:
        """A finished command from its profiling counters (device nanoseconds of ``clock``)."""
        if not self.record:
            return
        tid = self.tracks.get(track) or self.tracks.setdefault(track, len(self.tracks) + 1)
        self.events.append((tid, name, start_ns, end_ns, self.offsets[clock or track], args))

    def add_span(self, track: str, name: str, start_ns: int, end_ns: int, **args) -> None:
        """A host-measured span (``time.perf_counter_ns``) as a slice on ``track``."""
        if not self.record:
            return
        tid = self.tracks.setdefault(track, len(self.tracks) + 1)
        self.spans.append({"name": name, "ph": "X", "pid": 1, "tid": tid, "ts": start_ns / 1e3,
                           "dur": max((end_ns - start_ns) / 1e3, 0.001), "args": args})

    @property
    def slices(self) -> list[dict]:
        """Every slice: the device commands (on the host clock) and the host spans."""
        commands = []
        for tid, name, start_ns, end_ns, offset, args in list(self.events):
            start, end = (start_ns + offset) / 1e3, (end_ns + offset) / 1e3
            commands.append({"name": name, "ph": "X", "pid": 1, "tid": tid, "ts": start,
                             "dur": max(end - start, 0.001), "args": args})
        return commands + list(self.spans)

    def to_json(self) -> dict:
        meta = [{"name": "process_name", "ph": "M", "pid": 1, "args": {"name": "ssr-cl"}}]
        meta += [{"name": "thread_name", "ph": "M", "pid": 1, "tid": tid, "args": {"name": name}}
                 for name, tid in self.tracks.items()]
        return {"traceEvents": meta + sorted(self.slices, key=lambda s: s["ts"]),
                "displayTimeUnit": "ms"}

    @staticmethod
    def temporary_pattern(path) -> str:
        """A regular expression of the temporary names ``write`` uses for ``path`` (no folder)."""
        import re

        return rf"^{re.escape(os.path.basename(os.fspath(path)))}\.tmp-[0-9]+$"

    def write(self, path) -> None:
        from ssr_cl.errors import SsrError

        tmp = f"{path}.tmp-{os.getpid()}"
        try:
            with open(tmp, "w", encoding="utf-8") as f:
                json.dump(self.to_json(), f)
            os.replace(tmp, path)
        except OSError as error:  # an unwritable --trace path: one line, not a traceback
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise SsrError(f"cannot write the trace {path}: {error.strerror}") from None


def busy_overlap(slices: list[dict], track_a: int, track_b: int) -> float:
    """Total time (microseconds) during which both tracks have a slice running."""

    def intervals(tid):
        spans = sorted((s["ts"], s["ts"] + s["dur"]) for s in slices if s.get("tid") == tid)
        merged: list[list[float]] = []
        for a, b in spans:
            if merged and a <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], b)
            else:
                merged.append([a, b])
        return merged

    a, b = intervals(track_a), intervals(track_b)
    total, i, j = 0.0, 0, 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        total += max(0.0, hi - lo)
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return total
