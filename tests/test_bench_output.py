"""The output-path benchmarks in their CI size: they run, their JSON has the figures
docs/results.md "Output path" is written from, and those figures agree with one another.
No timing is asserted (the machine is shared)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def _in_root(monkeypatch):
    monkeypatch.chdir(ROOT)


def test_stage_split_puts_every_pass_and_copy_half_on_its_device():
    """The pipelined ideal's two stages: a pass by its placement (the SSR device's pyramids
    too), a copy's halves by the device they run on, the read-back on home only when asked, the
    frame's wall time nowhere."""
    from bench.common import stage_split_ms

    timings = {"gbuffer": 1.0, "lighting": 2.0, "compact": 0.5, "hiz": 4.0, "mips": 8.0, "ssr": 16.0,
               "merge": 0.25, "download_to_shared": 32.0, "upload_to_ssr": 64.0, "download_from_ssr": 128.0,
               "upload_from_shared": 256.0, "readback": 512.0, "frame_wall": 1024.0}
    hybrid = {"gbuffer": "main", "lighting": "main", "compact": "main", "hiz": "ssr", "mips": "ssr",
              "ssr": "ssr", "merge": "main"}
    assert stage_split_ms(timings, hybrid) == (1.0 + 2.0 + 0.5 + 0.25 + 32.0 + 256.0, 4.0 + 8.0 + 16.0 + 64.0 + 128.0)
    assert stage_split_ms(timings, hybrid, readback=True)[0] == 291.75 + 512.0
    single = {"gbuffer": "main", "ssr": "main"}  # a pass not listed ran on home
    assert stage_split_ms({k: timings[k] for k in ("gbuffer", "hiz", "ssr", "frame_wall")}, single) == (21.0, 0.0)
    placed = dict(hybrid, hiz="main")  # --place hiz=main: its time moves with it
    assert stage_split_ms(timings, placed) == (291.75 + 4.0, 216.0)


def test_gaps_busy_and_idle_of_each_device():
    """bench.gaps on a made-up trace: commands on two device clocks, overlapping ones merged,
    the idle stretch before each command summed a frame, frames outside the window left out."""
    from types import SimpleNamespace

    from bench.gaps import device_gaps

    ms = 1_000_000  # ns
    events = []
    for f in range(4):  # main: a 2 ms and an overlapping 1 ms command, then 3 ms idle; ssr offset 5 ms
        t = 10 * f * ms
        events += [(1, "a", t, t + 2 * ms, 0, {"frame": f}), (1, "b", t + 1 * ms, t + 3 * ms, 0, {"frame": f}),
                   (2, "c", t, t + 4 * ms, 5 * ms, {"frame": f})]
    trace = SimpleNamespace(offsets={"main device": 0, "ssr device": 5 * ms}, events=events)
    g = device_gaps(trace, 1, 3)  # frames 1 and 2
    main, ssr = g["main device"], g["ssr device"]
    assert main["commands_per_frame"] == 2 and main["busy_ms_per_frame"] == 3.0
    assert main["window_ms_per_frame"] == (23 - 10) / 2
    assert main["idle_before"] == [{"command": "a", "ms_per_frame": 3.5, "median_ms": 7.0, "per_frame": 0.5}]
    assert ssr["busy_ms_per_frame"] == 4.0 and ssr["idle_before"][0]["median_ms"] == 6.0


def test_gaps_of_one_device_count_the_switches_between_its_contexts():
    """bench.gaps' view of two contexts on one device: every command on the host's clock,
    merged; an idle stretch between two contexts' commands is a switch, between one context's
    own two commands it is not."""
    from types import SimpleNamespace

    from bench.gaps import one_device_gaps

    ms = 1_000_000  # ns
    events = []
    for f in range(4):  # main a 0-2, ssr b 3-4 (its clock 5 ms behind), main c 4.5-5, main d 5.5-6
        t = 10 * f * ms
        events += [(1, "a", t, t + 2 * ms, 0, {"frame": f}), (2, "b", t - 2 * ms, t - 1 * ms, 5 * ms, {"frame": f}),
                   (1, "c", t + 4.5 * ms, t + 5 * ms, 0, {"frame": f}), (1, "d", t + 5.5 * ms, t + 6 * ms, 0, {"frame": f})]
    trace = SimpleNamespace(offsets={"main device": 0, "ssr device": 5 * ms}, events=events)
    g = one_device_gaps(trace, 1, 3)  # frames 1 and 2: a b c d a b c d
    assert g["busy_ms_per_frame"] == 2 + 1 + 0.5 + 0.5
    assert g["window_ms_per_frame"] == (26 - 10) / 2
    assert g["switches_per_frame"] == 4 / 2  # a->b and b->c twice; c->d and d->a are main's own
    assert g["idle_at_switches_ms_per_frame"] == (1 + 0.5 + 1 + 0.5) / 2
    assert g["idle_within_a_context_ms_per_frame"] == (0.5 + 4 + 0.5) / 2
    assert g["idle_before"][0] == {"command": "a", "ms_per_frame": 2.0, "median_ms": 4.0, "per_frame": 0.5}


def test_gaps_runs(tmp_path):
    from bench import gaps
    from ssr_cl.devices import build_problem, list_devices

    pocl = [d.index for d in list_devices() if d.is_pocl and build_problem(d) is None]
    if not pocl:
        pytest.skip("no PoCL device")
    out = tmp_path / "gaps.json"  # both roles on one device, two contexts: works with any one device
    assert gaps.main(["--width", "48", "--height", "27", "--frames", "6", "--device", pocl[0], "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    now = data["summary"]["now"]
    assert now["period_ms"] > 0 and now["ideal_ms"] == max(now["main_stage_ms"], now["ssr_stage_ms"]) > 0
    run = data["runs"]["now"][0]
    assert set(run["devices"]) == {"main device", "ssr device"}
    for d in run["devices"].values():
        assert 0 < d["busy_ms_per_frame"] <= d["window_ms_per_frame"] + 1e-6
    one = run["one_device"]  # both roles on one device: the device as a whole too
    assert max(d["busy_ms_per_frame"] for d in run["devices"].values()) <= one["busy_ms_per_frame"] + 1e-6
    assert one["busy_ms_per_frame"] <= one["window_ms_per_frame"] + 1e-6 and one["switches_per_frame"] >= 1


def test_timeline_puts_each_command_after_its_enqueue_and_leaves_the_executor_as_it_was(tmp_path):
    """bench.timeline: every command of a shown frame starts at or after its enqueue, on the
    host's time line within a frame of the host's marks, and the wrappers are gone afterwards."""
    import re

    from bench import timeline
    from ssr_cl import executor, stage
    from ssr_cl.devices import build_problem, list_devices

    pocl = [d.index for d in list_devices() if d.is_pocl and build_problem(d) is None]
    if not pocl:
        pytest.skip("no PoCL device")
    before = executor.FrameExecutor._report, stage.DeviceStage.run
    out = tmp_path / "timeline.txt"
    assert timeline.main(["--device", pocl[0], "--width", "48", "--height", "27", "--frames", "8",
                          "--show", "1", "--out", str(out)]) == 0
    assert (executor.FrameExecutor._report, stage.DeviceStage.run) == before
    lines = out.read_text().splitlines()
    assert lines[1].startswith("--- frame 4")
    device = [ln for ln in lines if "  device  " in ln]
    host = [ln for ln in lines if "  host  " in ln]
    assert any("gbuffer" in ln for ln in device) and any("enqueued gbuffer" in ln for ln in host)
    def at(ln):
        return float(ln.split()[0])

    spans = {}  # frame -> (its start, its return) on the time line
    for ln in host:
        f = int(re.search(r"\(frame (-?\d+)\)$", ln).group(1))
        if "frame starts" in ln:
            spans[f] = (at(ln), spans.get(f, (None, None))[1])
        if "frame returned" in ln:
            spans[f] = (spans.get(f, (None, None))[0], at(ln))
    checked = 0
    for ln in device:  # each command was enqueued while the host rendered its frame
        f = int(re.search(r"frame +(\d+) ", ln.split("  device  ")[1]).group(1))
        queued = float(re.search(r"enqueued at +(-?[0-9.]+)", ln).group(1))
        start, end = spans.get(f, (None, None))
        if start is not None and end is not None:
            assert start - 50.0 <= queued <= end + 50.0, (ln, spans[f])
            checked += 1
    assert checked >= 5


def test_kernel_ab_times_a_variant_and_refuses_one_that_changes_the_image(tmp_path):
    from bench.kernel_ab import compare
    from ssr_cl.devices import build_problem, list_devices

    pocl = [d.index for d in list_devices() if d.is_pocl and build_problem(d) is None]
    if not pocl:
        pytest.skip("no PoCL device")
    source = (ROOT / "kernels" / "merge.cl").read_text()
    same = tmp_path / "merge_same.cl"
    same.write_text(source + "\n/* a variant that changes nothing */\n")
    r = compare(ROOT / "scenes" / "mirror_floor.toml", 64, 36, pocl[0], "merge", same, 2)
    assert r["outputs_identical"] == {"beauty": True} and r["kernel_file"] == "merge"
    assert len(r["samples_ms"]["checkout"]) == len(r["samples_ms"]["variant"]) == 2
    assert r["checkout_ms"] > 0 and r["variant_ms"] > 0 and r["ratio_median"] > 0
    other = tmp_path / "merge_other.cl"
    changed = source.replace("v3_mul(weight, reflection)", "v3_scale(v3_mul(weight, reflection), 0.5f)")
    assert changed != source
    other.write_text(changed)
    with pytest.raises(SystemExit, match="outputs differ"):
        compare(ROOT / "scenes" / "mirror_floor.toml", 64, 36, pocl[0], "merge", other, 2)
    assert compare(ROOT / "scenes" / "mirror_floor.toml", 64, 36, pocl[0], "merge", other, 2,
                   allow_different=True)["outputs_identical"] == {"beauty": False}


def test_kernel_ab_bundles_times_two_segments_a_work_item_against_one():
    from bench.kernel_ab import compare
    from ssr_cl.devices import build_problem, list_devices

    pocl = [d.index for d in list_devices() if d.is_pocl and build_problem(d) is None]
    if not pocl:
        pytest.skip("no PoCL device")
    for bundles in (1, 2):  # the same image bit for bit, whichever the device's own choice is
        r = compare(ROOT / "scenes" / "mirror_floor.toml", 72, 40, pocl[0], "ssr", None, 2, bundles=bundles)
        assert all(r["outputs_identical"].values()) and r["variant"].startswith(f"--bundles {bundles}")
        assert r["checkout_ms"] > 0 and r["variant_ms"] > 0
    with pytest.raises(SystemExit, match="--bundles is for"):
        compare(ROOT / "scenes" / "mirror_floor.toml", 72, 40, pocl[0], "merge", None, 2, bundles=1)


def test_frames_output_modes(tmp_path):
    from bench import frames

    out = tmp_path / "frames.json"
    assert frames.main(["--quick", "--outputs", "none,beauty,all", "--schedules", "single,lag1",
                        "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    w, h = data["size"]
    results = data["results"]
    assert set(results) == {f"{o} {s}" for o in ("none", "beauty", "all") for s in ("single", "lag1")}
    for name, r in results.items():
        assert r["period_ms"] > 0 and len(r["periods_ms"]) == data["frames"], name
        assert r["ideal_ms"] == max(r["main_stage_ms"], r["ssr_stage_ms"]) > 0
        assert math.isclose(r["over_ideal"], r["period_ms"] / r["ideal_ms"])
    assert results["none single"]["readback_bytes"] == 0 and results["none single"].get("readback", 0) == 0
    assert results["beauty lag1"]["readback_bytes"] == 16 * w * h  # RGBA float32 only
    assert results["all lag1"]["readback_bytes"] > results["beauty lag1"]["readback_bytes"]
    assert results["beauty lag1"]["ssr_stage_ms"] > 0 and results["beauty single"]["ssr_stage_ms"] == 0
    assert data["device_info"]["main"]["name"] and data["host"]["cpu_count"] >= 1
    if data["devices"]["main"] != data["devices"]["ssr"]:
        assert not any("one_device_ms" in r for r in results.values())


def test_frames_on_one_device_reports_the_sum_of_its_stages(tmp_path):
    """Both roles on one device: the two stages share its time, so the run also holds the
    period against main + SSR stage; a single run has no second stage to add."""
    from bench import frames
    from ssr_cl.devices import build_problem, list_devices

    pocl = [d.index for d in list_devices() if d.is_pocl and build_problem(d) is None]
    if not pocl:
        pytest.skip("no PoCL device")
    out = tmp_path / "frames.json"
    assert frames.main(["--quick", "--outputs", "none", "--schedules", "single,lag1", "--device", pocl[0],
                        "--json", str(out)]) == 0
    results = json.loads(out.read_text())["results"]
    hybrid, single = results["none lag1"], results["none single"]
    assert math.isclose(hybrid["one_device_ms"], hybrid["main_stage_ms"] + hybrid["ssr_stage_ms"])
    assert hybrid["ssr_stage_ms"] > 0 and hybrid["one_device_ms"] > hybrid["ideal_ms"]
    assert math.isclose(hybrid["over_one_device"], hybrid["period_ms"] / hybrid["one_device_ms"])
    assert "one_device_ms" not in single
    from ssr_cl.executor import HostWaits

    for r in (hybrid, single):  # medians of the frames' blocked host time, by kind
        assert set(r["host_wait_ms"]) == set(HostWaits.KINDS) and min(r["host_wait_ms"].values()) >= 0


def test_exr_anchor(tmp_path):
    from bench import exr_anchor

    out = tmp_path / "anchor.json"
    assert exr_anchor.main(["--quick", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    writes = data["writes"]
    for groups in ("all", "beauty"):
        for fmt in ("float", "half"):
            assert writes[f"{groups} zip {fmt}"]["bytes"] < writes[f"{groups} none {fmt}"]["bytes"]
        assert writes[f"{groups} none half"]["bytes"] < writes[f"{groups} none float"]["bytes"]
    assert all(v["frames_per_s"] > 0 for v in data["anchor"].values())


def test_host_costs_lists_every_call_with_a_positive_time(tmp_path):
    from bench import host_costs
    from ssr_cl.devices import build_problem, list_devices

    pocl = [d.index for d in list_devices() if d.is_pocl and build_problem(d) is None]
    if not pocl:
        pytest.skip("no PoCL device")
    out = tmp_path / "costs.json"
    assert host_costs.main(["--device", pocl[0], "--quick", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    costs = data["costs_us"]
    assert set(costs) == {"kernel_enqueue", "set_args_and_enqueue", "read_1mb", "write_1mb", "read_4kb",
                          "read_4kb_blocking", "wait_finished", "status", "profiling_pair", "user_event",
                          "callback_after_wait", "callback_after_wait_p90", "callback_while_busy"}
    assert all(v > 0 for v in costs.values())
    assert costs["callback_after_wait_p90"] >= costs["callback_after_wait"]
    assert data["switch_interval_s"] > 0
