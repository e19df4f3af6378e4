"""EXR channels and header round trips, atomic writes, previews and sequence names (ssr_cl.exr)."""

import os
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from ssr_cl import exr
from ssr_cl.errors import SsrError

H, W = 5, 7


def random_channels(seed=0, names=exr.CHANNEL_LAYOUT):
    rng = np.random.default_rng(seed)
    return {n: (rng.standard_normal((H, W)) * 10).astype(np.float32) for n in names}


def leftovers(directory):
    return [p.name for p in Path(directory).iterdir() if ".tmp-" in p.name]


def test_layout_is_the_contract():
    assert exr.CHANNEL_LAYOUT[:4] == ("R", "G", "B", "A")
    assert exr.CHANNEL_LAYOUT[-4:] == ("ref.R", "ref.G", "ref.B", "ref.A")
    assert len(exr.CHANNEL_LAYOUT) == len(set(exr.CHANNEL_LAYOUT)) == 32
    grouped = [n for names in exr.GROUPS.values() for n in names]
    assert sorted(grouped) == sorted(exr.CHANNEL_LAYOUT)


def test_float32_round_trip_of_every_channel_is_exact(tmp_path):
    ch = random_channels()
    ch["Z"][0, 0] = np.inf  # nothing hit
    ch["id"][:] = np.arange(H * W).reshape(H, W) - 1
    ch["extra.b"] = np.ones((H, W), np.float32)
    ch["extra.a"] = np.zeros((H, W), np.float32)
    path = tmp_path / "out.exr"
    exr.write_exr(path, ch)
    got, header = exr.read_exr(path)
    assert list(got) == list(exr.CHANNEL_LAYOUT) + ["extra.a", "extra.b"]
    for name, plane in ch.items():
        assert got[name].dtype == np.float32 and got[name].shape == (H, W)
        np.testing.assert_array_equal(got[name], plane, err_msg=name)
    assert header == {}
    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    inp.close()
    assert spec.getattribute("compression") == "zip"
    assert {str(f) for f in (spec.channelformats or [spec.format])} == {"float"}


def test_half_round_trip_keeps_z_and_id_float32(tmp_path):
    ch = random_channels(1)
    ch["Z"][1, 2] = np.inf
    ch["Z"][0, 0] = 1e6  # beyond half's range
    ch["id"][:] = 70001  # not representable in half
    path = tmp_path / "half.exr"
    exr.write_exr(path, ch, half=True)
    got, _ = exr.read_exr(path)
    for name, plane in ch.items():
        if name in ("Z", "id"):
            np.testing.assert_array_equal(got[name], plane, err_msg=name)
        else:
            # half has an 11-bit significand: round to nearest is within 2**-11 relative
            np.testing.assert_allclose(got[name], plane, rtol=2**-11, atol=2**-24, err_msg=name)
    inp = oiio.ImageInput.open(str(path))
    formats = dict(zip(inp.spec().channelnames, inp.spec().channelformats))
    inp.close()
    assert formats["Z"] == formats["id"] == oiio.TypeFloat
    assert formats["R"] == formats["ssr.A"] == oiio.TypeHalf


def test_channels_from_planes_and_back():
    rng = np.random.default_rng(2)
    planes = {
        "beauty": rng.random((4, H, W)),
        "depth": rng.random((H, W)),
        "normal": rng.random((3, H, W)),
        "id": np.full((H, W), -1),
        "ssr": rng.random((3, H, W)),  # no alpha
    }
    ch = exr.channels_from_planes(planes)
    assert set(ch) == {
        "R", "G", "B", "A", "Z", "N.X", "N.Y", "N.Z", "id", "ssr.R", "ssr.G", "ssr.B"
    }  # fmt: skip
    assert all(c.dtype == np.float32 and c.shape == (H, W) for c in ch.values())
    np.testing.assert_array_equal(ch["A"], planes["beauty"][3].astype(np.float32))
    np.testing.assert_array_equal(ch["N.Y"], planes["normal"][1].astype(np.float32))
    back = exr.planes_from_channels(ch)
    assert set(back) == set(planes)
    assert back["depth"].shape == (H, W) and back["ssr"].shape == (3, H, W)
    np.testing.assert_array_equal(back["beauty"], planes["beauty"].astype(np.float32))
    with pytest.raises(ValueError, match="unknown channel group"):
        exr.channels_from_planes({"beuaty": planes["beauty"]})
    with pytest.raises(ValueError, match="normal"):
        exr.channels_from_planes({"normal": planes["beauty"]})
    with pytest.raises(ValueError, match="depth"):
        exr.channels_from_planes({"beauty": planes["beauty"], "depth": np.zeros((2, 2))})


def test_header_round_trip(tmp_path):
    # a camera at (1, 2, 3) looking down -Z, column-vector convention: p_cam = M @ p_world
    world_to_camera = np.eye(4)
    world_to_camera[:3, 3] = [-1.0, -2.0, -3.0]
    rng = np.random.default_rng(3)
    world_to_ndc = rng.standard_normal((4, 4))
    header = {
        "worldToCamera": world_to_camera,
        "worldToNDC": world_to_ndc.tolist(),  # any 4x4 array_like
        "step_length": 0.1,
        "ssrcl:max_distance": 25.0,  # the namespace may be given
        "max_steps": 64,
        "method": "dda",
        "devices": {"main": "pthread-AMD", "ssr": "basic", "indices": [0, 1]},
        "time_gbuffer_ms": 1.25,
        "frame_times_ms": [float(i) / 3 for i in range(16)],  # 16 long, not a matrix
        "global_memory": 8 * 2**30,
        "reference": True,
        "projection": np.arange(16.0).reshape(4, 4),
    }
    path = tmp_path / "h.exr"
    exr.write_exr(path, random_channels(names=("R", "G", "B")), header)
    _, got = exr.read_exr(path)
    np.testing.assert_allclose(got["worldToCamera"], world_to_camera, rtol=1e-7)
    np.testing.assert_allclose(got["worldToNDC"], world_to_ndc, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(got["projection"], np.arange(16.0).reshape(4, 4))
    assert got["step_length"] == np.float32(0.1)  # float attributes are float32
    assert got["max_distance"] == 25.0
    assert got["max_steps"] == 64 and isinstance(got["max_steps"], int)
    assert got["method"] == "dda"
    assert got["devices"] == {"main": "pthread-AMD", "ssr": "basic", "indices": [0, 1]}
    assert got["time_gbuffer_ms"] == 1.25
    assert got["frame_times_ms"] == header["frame_times_ms"]  # JSON: exact doubles
    assert got["global_memory"] == str(8 * 2**30)
    assert got["reference"] == 1

    # In the file: OpenEXR's standard attributes, row-vector convention (the transpose).
    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    inp.close()
    attr = {a.name: a for a in spec.extra_attribs}
    assert attr["worldToCamera"].type == oiio.TypeMatrix44
    m_exr = np.asarray(attr["worldToCamera"].value).reshape(4, 4)
    np.testing.assert_array_equal(m_exr[3, :3], [-1.0, -2.0, -3.0])  # translation: last row
    p_world = np.array([1.0, 2.0, 3.0, 1.0])
    np.testing.assert_allclose(p_world @ m_exr, [0, 0, 0, 1])  # row vector * M_exr
    assert {"ssrcl:step_length", "ssrcl:devices:main", "ssrcl:max_distance"} <= set(attr)


def test_bad_header_fails_before_touching_the_disk(tmp_path):
    path = tmp_path / "x.exr"
    with pytest.raises(ValueError, match="worldToCamera"):
        exr.write_exr(path, random_channels(names=("R",)), {"worldToCamera": np.eye(3)})
    with pytest.raises(ValueError, match="ssrcl:thing"):
        exr.write_exr(path, random_channels(names=("R",)), {"thing": object()})
    assert list(tmp_path.iterdir()) == []


def test_bad_channels_raise():
    with pytest.raises(ValueError):
        exr.write_exr("unused.exr", {})
    with pytest.raises(ValueError, match="'G'"):
        exr.write_exr("unused.exr", {"R": np.zeros((2, 3)), "G": np.zeros((3, 2))})


def test_failed_write_leaves_existing_file_untouched(tmp_path, monkeypatch):
    path = tmp_path / "frame.exr"
    path.write_bytes(b"previous frame")
    real_write = exr._openexr_write

    def failing_write(tmp, header, pixels, threads):
        """Writes the file, then more of it, then fails, as a full disk would."""
        real_write(tmp, header, pixels, threads)
        with open(tmp, "ab") as f:
            f.write(b"\0" * 1000)
        raise RuntimeError("No space left on device")

    monkeypatch.setattr(exr, "_openexr_write", failing_write)
    with pytest.raises(SsrError) as info:
        exr.write_exr(path, random_channels())
    message = str(info.value)
    assert str(path) in message and "No space left" in message and "\n" not in message
    assert path.read_bytes() == b"previous frame"
    assert leftovers(tmp_path) == []


def test_open_failure_reported_and_cleaned(tmp_path, monkeypatch):
    def refusing_write(tmp, header, pixels, threads):
        raise RuntimeError("could not open\nfor reasons")

    monkeypatch.setattr(exr, "_openexr_write", refusing_write)
    with pytest.raises(SsrError, match="could not open for reasons"):
        exr.write_exr(tmp_path / "a.exr", random_channels(names=("R",)))
    assert list(tmp_path.iterdir()) == []


def test_every_compression_round_trips_and_is_recorded(tmp_path):
    from ssr_cl.settings import COMPRESSIONS

    assert set(COMPRESSIONS) == set(exr._COMPRESSIONS)
    ch = random_channels(3)
    for name in COMPRESSIONS:
        path = tmp_path / f"{name}.exr"
        exr.write_exr(path, ch, compression=name)
        got, _ = exr.read_exr(path)
        inp = oiio.ImageInput.open(str(path))
        assert inp.spec().getattribute("compression").startswith(name), name
        inp.close()
        if name in ("none", "rle", "zips", "zip", "piz"):  # lossless
            for c, plane in ch.items():
                assert got[c].tobytes() == plane.astype(np.float32).tobytes(), (name, c)
        else:  # lossy codecs of OpenEXR: still finite, same channels and size
            assert set(got) == set(ch) and all(np.isfinite(got[c]).all() for c in ("R", "G"))
    with pytest.raises(ValueError, match="compression"):
        exr.write_exr(tmp_path / "x.exr", ch, compression="lzma")


def test_missing_directory_is_one_line(tmp_path):
    path = tmp_path / "no" / "such" / "dir" / "out.exr"
    with pytest.raises(SsrError) as info:
        exr.write_exr(path, random_channels(names=("R",)))
    message = str(info.value)
    assert str(path) in message and "\n" not in message
    assert "No such file or directory" in message


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes anywhere")
def test_unwritable_directory_is_one_line(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(SsrError) as info:
            exr.write_exr(locked / "out.exr", random_channels(names=("R",)))
        message = str(info.value)
        assert str(locked / "out.exr") in message and "\n" not in message
        assert "Permission denied" in message
    finally:
        locked.chmod(0o700)


def test_unwritable_directory_as_root_too(tmp_path, monkeypatch):
    """Root ignores directory permissions: make creating the temporary file fail instead."""
    real_open = os.open

    def refuse(name, *args, **kwargs):
        if ".tmp-" in os.fspath(name):
            raise PermissionError(13, "Permission denied", os.fspath(name))
        return real_open(name, *args, **kwargs)

    monkeypatch.setattr(os, "open", refuse)
    path = tmp_path / "out.exr"
    with pytest.raises(SsrError) as info:
        exr.write_exr(path, random_channels(names=("R",)))
    assert str(info.value) == f"cannot write EXR {path}: Permission denied"


def test_output_is_a_directory(tmp_path):
    with pytest.raises(SsrError, match="is a directory"):
        exr.write_exr(tmp_path, random_channels(names=("R",)))


def test_overwrite_replaces_and_leaves_no_temp(tmp_path):
    path = tmp_path / "out.exr"
    exr.write_exr(path, {"R": np.zeros((H, W))})
    exr.write_exr(str(path), {"R": np.ones((H, W))})
    np.testing.assert_array_equal(exr.read_exr(path)[0]["R"], 1.0)
    assert leftovers(tmp_path) == []
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # like any new file, not 0600


def test_read_missing_and_corrupt(tmp_path):
    with pytest.raises(SsrError, match="no such file"):
        exr.read_exr(tmp_path / "missing.exr")
    junk = tmp_path / "junk.exr"
    junk.write_bytes(b"not an exr at all" * 10)
    with pytest.raises(SsrError, match="junk.exr"):
        exr.read_exr(junk)
    good = tmp_path / "good.exr"
    exr.write_exr(good, random_channels())
    truncated = tmp_path / "truncated.exr"
    data = good.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(SsrError) as info:
        exr.read_exr(truncated)
    assert "truncated.exr" in str(info.value) and "\n" not in str(info.value)


def test_tonemap_values_and_bad_input():
    planar = np.array([0.0, 0.18, 1.0, 1e3, -5.0, np.nan, np.inf, -np.inf], np.float32)
    planar = np.broadcast_to(planar, (3, 1, 8))
    out = exr.tonemap(planar)
    assert out.dtype == np.uint8 and out.shape == (1, 8, 3)
    row = out[0, :, 0]
    assert row[0] == 0 and row[4] == 0 and row[5] == 0 and row[7] == 0  # 0, negative, NaN, -inf
    assert row[3] == 255 and row[6] == 255  # very bright and +inf are white
    assert 0 < row[1] < row[2] < 255  # monotonic in between
    # an interleaved image gives the same result
    np.testing.assert_array_equal(exr.tonemap(np.moveaxis(planar, 0, -1)), out)
    # 0.18 through the curve then sRGB, by hand
    x = 0.18
    t = x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14)
    assert row[1] == round(255 * (1.055 * t ** (1 / 2.4) - 0.055))
    with pytest.raises(ValueError):
        exr.tonemap(np.zeros((4, 4)))


def test_preview_png(tmp_path):
    rng = np.random.default_rng(4)
    rgb = rng.random((3, H, W)).astype(np.float32) * 4
    rgb[0, 0, 0] = np.nan
    rgb[1, 0, 0] = np.inf
    path = tmp_path / "preview.png"
    exr.write_preview(path, rgb)
    inp = oiio.ImageInput.open(str(path))
    assert inp.format_name() == "png"
    pixels = inp.read_image(oiio.TypeUInt8)
    inp.close()
    np.testing.assert_array_equal(pixels, exr.tonemap(rgb))
    assert leftovers(tmp_path) == []
    with pytest.raises(ValueError):
        exr.write_png(path, np.zeros((H, W, 3), np.float32))
    with pytest.raises(SsrError, match="missing"):
        exr.write_png(tmp_path / "missing" / "p.png", np.zeros((H, W, 3), np.uint8))


def test_frame_path():
    assert exr.frame_path("out.exr", 7, 10) == "out.0007.exr"
    assert exr.frame_path("a/b.v2.exr", 0, 1) == "a/b.v2.0000.exr"
    assert exr.frame_path("out", 3, 5) == "out.0003"
    assert exr.frame_path("out.exr", 12345, 20000) == "out.12345.exr"
    assert exr.frame_path("out.exr", 9999, 10000) == "out.9999.exr"
    assert exr.frame_path("out.exr", 5, 10001) == "out.00005.exr"
    assert exr.frame_path(Path("d/out.exr"), 1, 2) == Path("d/out.0001.exr")
    with pytest.raises(ValueError):
        exr.frame_path("out.exr", 10, 10)
