"""Regenerate the pictures of the README: ``python docs/make_images.py``.

Renders scenes/mirror_floor.toml at 640x360 in single mode with the ray-traced reference and
writes docs/images/mirror_floor.png: beauty, direct lighting, the SSR reflection (radiance times
confidence) and the reference reflection, tone-mapped side by side.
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


if __name__ == "__main__":
    main()
