"""The EXR header's camera in OpenEXR's conventions (docs/channels.md): P, Z and the pixel grid
agree through ``worldToCamera`` and ``worldToNDC``, read both as our column-vector matrices and
raw from the file in OpenEXR's row-vector layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from ssr_cl.cli import main
from ssr_cl.exr import read_exr

SCENES = Path(__file__).resolve().parent.parent / "scenes"
W, H = 40, 24


def _raw_matrix(path, name):
    inp = oiio.ImageInput.open(str(path))
    attrs = {a.name: a for a in inp.spec().extra_attribs}
    inp.close()
    assert attrs[name].type == oiio.TypeMatrix44
    return np.asarray(attrs[name].value, dtype=np.float64).reshape(4, 4)


def test_p_z_and_pixel_grid_agree_through_both_matrices(tmp_path):
    out = tmp_path / "c.exr"
    assert main(["render", str(SCENES / "mirror_floor.toml"), "-o", str(out),
                 "--width", str(W), "--height", str(H)]) == 0
    ch, header = read_exr(out)
    hit = ch["id"] >= 0
    assert hit.sum() > W * H // 4  # most of mirror_floor's pixels see geometry
    p = np.stack([ch["P.X"], ch["P.Y"], ch["P.Z"], np.ones((H, W), np.float32)], -1)[hit].astype(np.float64)
    ys, xs = np.mgrid[0:H, 0:W]
    centre = np.stack([(xs + 0.5) / W, (ys + 0.5) / H], -1)[hit]

    for to_cam, to_ndc in ((header["worldToCamera"], header["worldToNDC"]),
                           (_raw_matrix(out, "worldToCamera").T, _raw_matrix(out, "worldToNDC").T)):
        cam = p @ to_cam.T
        # +z is the viewing direction: camera z is the Z channel. P is float32 of points a few
        # metres away (~1e-6 relative), the matrix float32 in the file: 1e-4 relative is loose.
        np.testing.assert_allclose(cam[:, 2], ch["Z"][hit], rtol=1e-4)
        assert np.all(cam[:, 3] == 1.0)
        ndc = p @ to_ndc.T
        xy = ndc[:, :2] / ndc[:, 3:4]
        # (0, 0) upper-left, (1, 1) lower-right, pixel centres at (x + .5)/W, (y + .5)/H; a
        # pixel is 1/40 wide, 1e-4 is 0.4 % of one (float32 positions and matrices)
        np.testing.assert_allclose(xy, centre, atol=1e-4)
        z = ndc[:, 2] / ndc[:, 3]
        assert np.all((z > 0) & (z < 1))
        # left-handed: x right, y up, z forward has determinant -1 against the right-handed world
        assert np.linalg.det(to_cam[:3, :3]) < 0
        # x grows to the right and y upwards across the image
        left, right = p[centre[:, 0] < 0.3], p[centre[:, 0] > 0.7]
        assert (left @ to_cam.T)[:, 0].max() < (right @ to_cam.T)[:, 0].min()
        rows = centre[:, 1]  # the upper rows may be sky (no hit): split the hit rows in two
        top, bottom = p[rows < np.median(rows) - 0.05], p[rows > np.median(rows) + 0.05]
        top_y = (top @ to_cam.T)[:, 1] / (top @ to_cam.T)[:, 2]
        bottom_y = (bottom @ to_cam.T)[:, 1] / (bottom @ to_cam.T)[:, 2]
        assert top_y.min() > bottom_y.max()
