"""Whole-frame analytic checks: a perfect mirror floor under a box.

The reflection of the view ray off the plane y = 0 is known in closed form, so the pixel where
SSR finds its hit can be checked against the analytic reflection, for both methods; and where
the ray-traced reference's hit is visible on screen, SSR and the reference must agree.
"""

import numpy as np
import pytest

from ssr_cl.devices import Roles
from ssr_cl.pipeline import SingleSchedule
from ssr_cl.passes.ssr import STATUS_HIT, SsrParams
from ssr_cl.scene import scene_from_dict
from ssr_cl.settings import RenderSettings

BOX_LO, BOX_HI = np.array([-0.5, 0.0, -0.5]), np.array([0.5, 1.2, 0.5])


def mirror_scene(w=96, h=64):
    return scene_from_dict({
        "camera": {"position": [0.3, 1.4, 3.2], "look_at": [0.0, 0.4, 0.0], "fov_y": 50.0,
                   "width": w, "height": h},
        "environment": {"color": [0.1, 0.1, 0.12]},
        "lights": [{"type": "directional", "direction": [-0.3, -1.0, -0.5], "intensity": 2.0}],
        "materials": [
            {"name": "mirror", "base_color": [1.0, 1.0, 1.0], "roughness": 0.0, "metalness": 1.0},
            {"name": "matte", "base_color": [0.8, 0.3, 0.2], "roughness": 1.0, "metalness": 0.0},
        ],
        "objects": [
            {"mesh": "plane", "size": [20.0, 20.0], "material": "mirror"},
            {"mesh": "box", "extents": [1.0, 1.2, 1.0], "translate": [0.0, 0.6, 0.0], "material": "matte"},
        ],
    })


def analytic_hits(frame):
    """For floor pixels: where the mirrored view ray hits the box, projected to pixels."""
    cam = frame.camera
    p = frame.images["position"].reshape(3, -1).T.astype(np.float64)
    v = p - cam.position
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    r = v * np.array([1.0, -1.0, 1.0])  # reflect about +Y
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (BOX_LO - p) / r, (BOX_HI - p) / r
    t_near = np.nanmax(np.minimum(t0, t1), axis=1)
    t_far = np.nanmin(np.maximum(t0, t1), axis=1)
    hit = (t_near <= t_far) & (t_near > 1e-4)
    q = p + t_near[:, None] * r
    clip = (cam.world_to_clip @ np.c_[q, np.ones(len(q))].T).T
    with np.errstate(divide="ignore", invalid="ignore"):
        px = np.c_[(clip[:, 0] / clip[:, 3] + 1) / 2 * cam.width, (1 - clip[:, 1] / clip[:, 3]) / 2 * cam.height]
    # visible on screen: in front, inside, and not hidden behind the box's own front faces
    on_screen = hit & (clip[:, 3] > 0) & (px[:, 0] >= 0) & (px[:, 0] < cam.width) & (px[:, 1] >= 0) & (px[:, 1] < cam.height)
    return hit, on_screen, px, q


@pytest.mark.parametrize("method", ["linear", "dda", "hiz"])
def test_ssr_hit_pixel_matches_the_analytic_mirror(device, method):
    scene = mirror_scene()
    params = SsrParams(step_length=0.01, max_distance=8.0, max_steps=1024, thickness=0.05)
    settings = RenderSettings(ssr_method=method, ssr=params, reference=True, ssr_debug=True)
    frame = next(SingleSchedule(scene, settings, Roles(device.info, device.info, "test")).frames(1))[1]
    floor = (frame.images["material"] == 0).ravel()
    status = frame.images["ssr_status"].ravel()
    hit_px = frame.images["ssr_hit_px"].reshape(2, -1).T
    hit, on_screen, px, q = analytic_hits(frame)
    # the box point the mirror shows must itself be visible: its depth in the G-buffer equals
    # its own view depth (the box does not hide its own back faces from the mirror's view)
    depth = frame.images["depth"]
    ix = np.clip(px[:, 0].astype(int), 0, frame.camera.width - 1)
    iy = np.clip(px[:, 1].astype(int), 0, frame.camera.height - 1)
    view_z = -(frame.camera.world_to_view @ np.c_[q, np.ones(len(q))].T)[2]
    visible = on_screen & (np.abs(depth[iy, ix] - view_z) < 0.02 * view_z)
    expected = floor & visible
    found = floor & (status == STATUS_HIT)
    assert expected.sum() > 200  # a real reflection of the box, not a handful of pixels
    both = expected & found
    assert both.sum() > 0.9 * expected.sum(), "SSR finds the box wherever the mirror shows it"
    err = np.linalg.norm(hit_px[both] - px[both], axis=1)
    assert np.percentile(err, 95) < 1.5 and err.max() < 3.0  # within one or two pixels
    # no hits where the analytic reflection misses the box (false hits), beyond edge pixels
    false_hits = floor & found & ~hit
    assert false_hits.sum() < 0.02 * found.sum()

    # SSR against the ray-traced reference where the reference's hit is on screen
    ref = frame.images["ref"]
    ssr = frame.images["ssr"].astype(np.float32)
    agree = both.reshape(depth.shape) & (ref[3] > 0.5) & (ssr[3] > 0.99)
    assert agree.sum() > 100
    # the box is Lambert-like (roughness 1): its radiance barely depends on the view direction,
    # so the screen-space colour (seen from the camera) must match the reference (seen along
    # the reflected ray) to a few percent, apart from its weak specular lobe and half rounding
    rel = np.abs(ssr[:3, agree] - ref[:3, agree]) / (np.abs(ref[:3, agree]) + 1e-3)
    assert np.median(rel) < 0.05
    assert ref[3][agree].all()
