"""Regenerate the pictures of the README: ``python docs/make_images.py``.

- docs/images/mirror_floor.png: scenes/mirror_floor.toml from its camera path's first key at
  640x360 in single mode with the
  ray-traced reference: beauty, direct lighting, the SSR reflection (radiance times
  confidence) and the reference reflection, tone-mapped side by side;
- docs/images/trace.png: the time line of a pipelined hybrid run (``--mode hybrid --frames 8
  --cpu-split``, run in a subprocess so that the split applies), drawn from its
  Chrome/Perfetto trace: both devices, the copies and the writer thread;
- ``python docs/make_images.py ssr TAG``: docs/images/ssr_TAG_glossy_corridor.png and
  ssr_TAG_heavy.png at 640x360 (issue 13's before/after): beauty, the SSR reflection (radiance
  times confidence), the reference reflection, and where SSR's hit colour is off by > 0.1
  tone-mapped (red) or missing (blue) on reference-visible near-mirror pixels
  (``bench.ssr_quality.quality``).
"""

import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ssr_cl.devices import Device, choose_roles, list_devices  # noqa: E402
from ssr_cl.exr import tonemap  # noqa: E402
from ssr_cl.pipeline import SingleSchedule  # noqa: E402
from ssr_cl.scene import load_scene  # noqa: E402
from ssr_cl.settings import RenderSettings  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    scene = load_scene(ROOT / "scenes" / "mirror_floor.toml").with_size(640, 360)
    # the picture shows the camera path's first key (a still uses [camera] since issue 16)
    scene = dataclasses.replace(scene, camera=scene.camera_at(0, 2))
    roles = choose_roles(list_devices())
    _, frame = next(SingleSchedule(scene, RenderSettings(reference=True), roles).frames(1))
    im = frame.images
    ssr = im["ssr"].astype("float32")
    panels = [
        ("beauty (R G B)", im["beauty"][:3]),
        ("direct lighting (direct.*)", im["direct"]),
        ("SSR reflection x confidence (ssr.*)", ssr[:3] * ssr[3]),
        ("ray-traced reference (ref.*)", im["ref"][:3] * im["ref"][3]),
    ]
    fig, axes = plt.subplots(2, 2, figsize=(12.8, 7.6), dpi=100)
    for ax, (title, rgb) in zip(axes.ravel(), panels):
        ax.imshow(tonemap(rgb))
        ax.set_title(title, fontsize=11)
        ax.axis("off")
    fig.tight_layout()
    out = ROOT / "docs" / "images" / "mirror_floor.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    print(f"wrote {out}")


def trace_image() -> None:
    import json
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        trace = Path(tmp) / "t.json"
        subprocess.run([sys.executable, "-m", "ssr_cl", "render", str(ROOT / "scenes" / "mirror_floor.toml"),
                        "-o", str(Path(tmp) / "f.exr"), "--mode", "hybrid", "--frames", "8", "--width", "320",
                        "--height", "180", "--cpu-split", "--trace", str(trace)], check=True)
        data = json.loads(trace.read_text())
    names = {e["tid"]: e["args"]["name"] for e in data["traceEvents"] if e["name"] == "thread_name"}
    slices = [e for e in data["traceEvents"] if e["ph"] == "X" and names.get(e["tid"]) != "balance"]
    t0 = min(s["ts"] for s in slices)
    tracks = [n for n in ("main device", "copies", "ssr device", "host") if n in names.values()]
    colours = {"gbuffer": "#4c72b0", "lighting": "#dd8452", "pack": "#55a868", "compact": "#8172b3",
               "merge": "#c44e52", "ssr": "#937860"}
    fig, ax = plt.subplots(figsize=(12.8, 3.2), dpi=100)
    for row, track in enumerate(tracks):
        for s in (s for s in slices if names[s["tid"]] == track):
            name = s["name"].split()[0]
            ax.broken_barh([((s["ts"] - t0) / 1e3, s["dur"] / 1e3)], (row - 0.4, 0.8),
                           facecolors=colours.get(name, "#999999"), edgecolor="white", linewidth=0.3)
            if track in ("main device", "ssr device") and s["dur"] > 4e3:
                ax.text((s["ts"] - t0 + s["dur"] / 2) / 1e3, row, f"{name} {s['args'].get('frame', '')}",
                        ha="center", va="center", fontsize=7, color="white")
    ax.set_yticks(range(len(tracks)), tracks)
    ax.invert_yaxis()
    ax.set_xlabel("ms")
    ax.set_title("pipelined hybrid (lag 1) on the split CPU: the SSR of frame N runs while the main device renders N+1")
    fig.tight_layout()
    out = ROOT / "docs" / "images" / "trace.png"
    fig.savefig(out)
    print(f"wrote {out}")


def ssr_images(tag: str, scenes=("glossy_corridor", "heavy")) -> None:
    import numpy as np

    from bench.ssr_quality import NEAR_MIRROR, OFF
    from ssr_cl.renderer import SingleDeviceRenderer
    from ssr_cl.ssr_params import SsrParams
    from ssr_cl.sweep import tonemap as tm

    device = Device.open(choose_roles(list_devices()).main)
    for name in scenes:
        scene = load_scene(ROOT / "scenes" / f"{name}.toml").with_size(640, 360)
        settings = RenderSettings(reference=True, ssr=SsrParams(), ssr_debug=True)
        im = SingleDeviceRenderer(device, scene, settings).render().images
        ssr, ref = im["ssr"].astype("float32"), im["ref"]
        pool = np.isfinite(im["depth"]) & (im["orm"][1] <= NEAR_MIRROR) & (ref[3] > 0.5)
        hit = im["ssr_status"] == 1
        off = pool & hit & ~(np.abs(tm(ssr[:3]) - tm(ref[:3])).max(axis=0) <= OFF)
        marks = np.stack([off, np.zeros_like(off), pool & ~hit]).astype("float32")
        marks = np.moveaxis(marks + 0.35 * (pool & ~marks.any(axis=0)), 0, -1)  # grey: found and right
        panels = [("beauty", tonemap(im["beauty"][:3])), ("SSR reflection x confidence", tonemap(ssr[:3] * ssr[3])),
                  ("ray-traced reference x visibility", tonemap(ref[:3] * ref[3])),
                  (f"near-mirror, ref visible: red off > {OFF:g}, blue missed, grey right", marks)]
        fig, axes = plt.subplots(2, 2, figsize=(12.8, 7.6), dpi=100)
        for ax, (title, rgb) in zip(axes.ravel(), panels):
            ax.imshow(rgb, interpolation="nearest")
            ax.set_title(title, fontsize=11)
            ax.axis("off")
        fig.suptitle(f"{name} 640x360, SSR defaults ({tag})", fontsize=11)
        fig.tight_layout()
        out = ROOT / "docs" / "images" / f"ssr_{tag}_{name}.png"
        fig.savefig(out)
        plt.close(fig)
        print(f"wrote {out}")


if __name__ == "__main__":
    import sys

    if sys.argv[1:2] == ["ssr"]:
        ssr_images(sys.argv[2] if len(sys.argv) > 2 else "after")
    else:
        main()
        trace_image()
