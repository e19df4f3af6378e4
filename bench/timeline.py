"""The host and the device on one time line, frame by frame: when each command was enqueued,
when it started and ended, and where the host thread was (its waits, its pass enqueues, its
reports, the frame's hand-over).

    python -m bench.timeline [--device SPEC] [--scene scenes/mirror_floor.toml]
                             [--width 1280 --height 720] [--mode lag1|lag0|single]
                             [--frames 80] [--show 2] [--out FILE]

Where ``bench.gaps`` says how long a device sat idle, this says why: a command's QUEUED counter
(the host's enqueue, on the device clock) against its START shows whether the device waited for
the host (START right after QUEUED: the host was late) or the host ran ahead and the command
waited for the device, another command or another context (START long after QUEUED). Host
marks come from ``time.perf_counter`` wrapped around ``FrameExecutor._render``, ``DeviceStage.run``,
``HostWaits`` and ``FrameExecutor._report`` (the executor's own code, monkeypatched in this
process only); each frame is put on the device clock by its G-buffer's enqueue (the host time
right after the enqueue returned against that command's QUEUED), so a host mark is a few
microseconds late at most. The wrappers and the counters' reads add host time (the period is
printed): read it for the order of things and the gaps between them, not for the period itself.
Both roles on one device by default (``--device``), two contexts of it, as ``bench.gaps``.
What it showed on an H200 and an H100 (2026-12-25): ``docs/gpu.md``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / "scenes" / "mirror_floor.toml"


def _parse(argv):
    ap = argparse.ArgumentParser(prog="python -m bench.timeline", description=__doc__.splitlines()[0])
    ap.add_argument("--device", default=None, help="SPEC of the device both roles run on (default: the first)")
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--mode", default="lag1", choices=("lag1", "lag0", "single"))
    ap.add_argument("--frames", type=int, default=80, help="frames rendered (default 80)")
    ap.add_argument("--show", type=int, default=2, help="frames printed, from the middle on (default 2)")
    ap.add_argument("--out", default=None, help="write the time line here as well as to stdout")
    return ap.parse_args(argv)


class Recorder:
    """The wrappers: host marks (perf_counter ns, frame, label) and reported commands (frame,
    device, name, QUEUED, START, END in device ns)."""

    def __init__(self):
        self.marks: list[tuple[int, int, str]] = []
        self.commands: list[tuple[int, str, str, int, int, int]] = []
        self.frame = -1

    def mark(self, label: str) -> None:
        self.marks.append((time.perf_counter_ns(), self.frame, label))

    def install(self, monkey) -> None:
        import pyopencl as cl

        from ssr_cl import executor, stage

        info = cl.profiling_info
        recorder = self
        report, render, run = executor.FrameExecutor._report, executor.FrameExecutor._render, stage.DeviceStage.run
        enter, leave = executor.HostWaits.__enter__, executor.HostWaits.__exit__

        def _report(self, items, frame, timings):
            recorder.mark(f"report of frame {frame} ({len(items)} items)")
            report(self, items, frame, timings)
            for item in items:
                for ev in item.events:
                    recorder.commands.append((frame, item.device, item.name, ev.get_profiling_info(info.QUEUED),
                                              ev.get_profiling_info(info.START), ev.get_profiling_info(info.END)))
            recorder.mark(f"report of frame {frame} done")

        def _render(self, k, camera, plan, held):
            recorder.frame = k
            recorder.mark("frame starts")
            try:
                return render(self, k, camera, plan, held)
            finally:
                recorder.mark("frame returned")

        def _run(self, name, wait_for=None):
            event = run(self, name, wait_for)
            recorder.mark(f"enqueued {name}")
            return event

        def _enter(self):
            recorder.mark(f"waits: {self._kind}")
            return enter(self)

        def _exit(self, *exc):
            done = leave(self, *exc)
            recorder.mark(f"waited: {self._kind}")
            return done

        monkey(executor.FrameExecutor, "_report", _report)
        monkey(executor.FrameExecutor, "_render", _render)
        monkey(stage.DeviceStage, "run", _run)
        monkey(executor.HostWaits, "__enter__", _enter)
        monkey(executor.HostWaits, "__exit__", _exit)

    def lines(self, first: int, count: int) -> list[str]:
        """The time line of frames ``first .. first + count - 1``, in microseconds from each
        frame's G-buffer enqueue."""
        queued = {c[0]: c[3] for c in self.commands if c[2] == "gbuffer"}
        enqueued = {m[1]: m[0] for m in self.marks if m[2] == "enqueued gbuffer"}
        offsets = [enqueued[k] - queued[k] for k in queued if k in enqueued]
        if not offsets:
            return ["(no G-buffer command was reported: nothing to align)"]
        offset = statistics.median(offsets)  # host ns - device ns, one value for the run
        out = []
        for k in range(first, first + count):
            if k not in enqueued:
                continue
            t0 = enqueued[k]
            rows = [(t, f"host    {label} (frame {f})") for t, f, label in self.marks if t0 - 1_000_000 <= t <= t0 + 8_000_000]
            for f, device, name, q, a, b in self.commands:
                q, a, b = q + offset, a + offset, b + offset
                if t0 - 1_000_000 <= a <= t0 + 8_000_000:
                    rows.append((a, f"device  {device:5s} {name[:44]:44s} frame {f:3d}  {(b - a) / 1e3:7.1f} us, "
                                    f"enqueued at {(q - t0) / 1e3:8.1f}, started {(a - q) / 1e3:7.1f} after"))
            out.append(f"--- frame {k} (microseconds from its G-buffer's enqueue)")
            out += [f"{(t - t0) / 1e3:9.1f}  {text}" for t, text in sorted(rows)]
        return out


def main(argv=None) -> int:
    args = _parse(argv)
    from bench.common import pick_device
    from ssr_cl import devices
    from ssr_cl.scene import load_scene
    from ssr_cl.schedules import make_renderer
    from ssr_cl.settings import RenderSettings

    recorder = Recorder()
    undo = []

    def monkey(owner, name, value):
        undo.append((owner, name, getattr(owner, name)))
        setattr(owner, name, value)

    recorder.install(monkey)
    try:
        info = pick_device(args.device)
        roles = devices.Roles(info, info, "bench.timeline: both roles on one device")
        scene = load_scene(args.scene).with_size(args.width, args.height)
        settings = RenderSettings(mode="single" if args.mode == "single" else "hybrid",
                                  lag=1 if args.mode == "lag1" else 0, aov=())
        renderer = make_renderer(scene, settings, roles)
        renderer.trace.record = False
        arrivals = []
        for _, _ in renderer.frames(args.frames):
            arrivals.append(time.perf_counter())
    finally:
        for owner, name, value in reversed(undo):
            setattr(owner, name, value)
    periods = [(b - a) * 1e3 for a, b in zip(arrivals, arrivals[1:])]
    lines = [f"{info.name} ({info.platform_version}), {Path(args.scene).name} {args.width}x{args.height}, "
             f"{args.mode}, {args.frames} frames: period {statistics.median(periods[3:] or periods):.3f} ms "
             "(median, with the wrappers' own host time)"]
    lines += recorder.lines(args.frames // 2, args.show)
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
