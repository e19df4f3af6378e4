"""Regenerate the pictures of the README: ``python docs/make_images.py``.

- docs/images/mirror_floor.png: scenes/mirror_floor.toml at 640x360 in single mode with the
  ray-traced reference: beauty, direct lighting, the SSR reflection (radiance times
  confidence) and the reference reflection, tone-mapped side by side;
- docs/images/trace.png: the time line of a pipelined hybrid run (``--mode hybrid --frames 8
  --cpu-split``, run in a subprocess so that the split applies), drawn from its
  Chrome/Perfetto trace: both devices, the copies and the writer thread.
"""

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


if __name__ == "__main__":
    main()
    trace_image()
