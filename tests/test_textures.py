"""Textures: the numpy side (sRGB decoding, mip chains, lookups, tangent frames) against
independent answers, and the G-buffer's textured albedo, orm and normal against analytic UV
mappings of quads and a plane written as glTF by trimesh (assets made here, in tmp_path)."""

from __future__ import annotations

import math

import numpy as np
import pyopencl as cl
import pytest
import trimesh
from PIL import Image
from trimesh.visual.material import PBRMaterial

from ssr_cl import textures as tx
from ssr_cl.bvh import build_bvh
from ssr_cl.camera import CameraMatrices
from ssr_cl.features import scene_features
from ssr_cl.passes.gbuffer import GBufferPass
from ssr_cl.scene import scene_from_dict
from ssr_cl.stage import DeviceStage

# float16 texels: relative rounding 2^-11 ~ 4.9e-4; 1e-3 absolute covers values in [0, 1]
HALF_TOL = 1e-3


# ---------------------------------------------------------------------------------------------
# numpy side
# ---------------------------------------------------------------------------------------------
def test_srgb_decoding_matches_openimageio():
    import OpenImageIO as oiio

    x = np.linspace(0.0, 1.0, 256, dtype=np.float32).reshape(1, 256, 1).repeat(3, axis=2)
    buf = oiio.ImageBuf(oiio.ImageSpec(256, 1, 3, oiio.FLOAT))
    buf.set_pixels(oiio.ROI(), x)
    out = oiio.ImageBufAlgo.colorconvert(buf, "sRGB", "linear")
    ref = out.get_pixels(oiio.FLOAT)[0, :, 0]
    # OpenColorIO (behind OIIO) evaluates the curve in float32 with a fast pow: it is within
    # 2.4e-5 relative of the exact curve, and its toe slope is 12.9232 (the standard: 12.92):
    # under 1e-6 absolute below 0.04; a wrong curve (gamma 2.2) is off by up to 8.5e-3
    np.testing.assert_allclose(tx.srgb_to_linear(x[0, :, 0]), ref, rtol=5e-5, atol=1e-6)
    assert np.abs(x[0, :, 0] ** 2.2 - ref).max() > 5e-3
    # the two ends and the linear segment's end by the standard's formula
    assert tx.srgb_to_linear(0.0) == 0.0 and abs(tx.srgb_to_linear(1.0) - 1.0) < 1e-12
    assert abs(tx.srgb_to_linear(0.04045) - 0.04045 / 12.92) < 1e-12


def test_mip_chain_box_filter_and_odd_sizes():
    rng = np.random.default_rng(0)
    img = rng.random((5, 6, 4), dtype=np.float32)
    levels = tx.mip_chain(img)
    assert [lv.shape[:2] for lv in levels] == [(5, 6), (2, 3), (1, 1)]
    np.testing.assert_allclose(levels[1][0, 0], img[0:2, 0:2].mean(axis=(0, 1)), rtol=1e-6)
    np.testing.assert_allclose(levels[1][1, 2], img[2:4, 4:6].mean(axis=(0, 1)), rtol=1e-6)
    store = tx.build_store([tx.Texture(img), tx.Texture(img[:1, :1])])
    assert store.info[0, 0] == 3 and store.info[1, 0] == 1
    assert tuple(store.info[1, 4:7]) == (5 * 6 + 2 * 3 + 1, 1, 1)  # after texture 0's levels
    assert store.texels.shape == (5 * 6 + 2 * 3 + 1 + 1, 4)


def test_bilinear_reference_at_texel_centres_and_wrap_modes():
    img = np.arange(3 * 4 * 4, dtype=np.float32).reshape(3, 4, 4)
    u = (np.arange(4) + 0.5) / 4
    np.testing.assert_array_equal(tx.bilinear(img, u, np.full(4, 0.5 / 3)), img[0])
    # half-way between texel 3 and the next: repeat wraps to texel 0, clamp stays at 3,
    # mirror reflects onto texel 3 itself
    u_edge, v0 = np.array([1.0]), np.array([0.5 / 3])
    np.testing.assert_allclose(tx.bilinear(img, u_edge, v0, (tx.REPEAT, 0))[0], (img[0, 3] + img[0, 0]) / 2)
    np.testing.assert_allclose(tx.bilinear(img, u_edge, v0, (tx.CLAMP, 0))[0], img[0, 3])
    np.testing.assert_allclose(tx.bilinear(img, u_edge, v0, (tx.MIRROR, 0))[0], img[0, 3])


def test_tangent_frame_of_an_analytic_mapping():
    # quad in z = 0, u along +x, v (glTF, down the image) along -y: T = +x, handedness +1
    tri = np.array([[[-1, -1, 0], [1, -1, 0], [1, 1, 0]]], float)
    uv = np.array([[[0, 1], [1, 1], [1, 0]]], float)
    np.testing.assert_allclose(tx.triangle_tangents(tri, uv), [[1, 0, 0, 1]], atol=1e-6)
    # mirrored in u: T = -x, and B = w (N x T) must still be +y, so w = -1
    uv_m = uv.copy()
    uv_m[..., 0] = 1 - uv_m[..., 0]
    np.testing.assert_allclose(tx.triangle_tangents(tri, uv_m), [[-1, 0, 0, -1]], atol=1e-6)
    # uv area 0.5, world area 2: bias 0.5 log2(1/4) = -1
    np.testing.assert_allclose(tx.triangle_lod_bias(tri, uv), [-1.0])


def test_corner_tangents_average_shared_vertices_by_angle():
    """A bent strip of two quads (a crease along x = 0, UV u along the strip): the corners on
    the crease are one vertex of both quads, so their tangent is the angle-weighted mean of
    the two faces' tangents (here the faces meet at 90 degrees, each corner angle 90 or 45
    degrees); the outer corners keep their face's. Handedness stays the face's."""
    h = math.sqrt(0.5)
    # quad A from x = -1 to 0 in z = 0; quad B from the crease down at 45 degrees each side
    pa = np.array([[-1, 0, 0], [0, 0, 0], [0, 1, 0], [-1, 1, 0]], float)
    pb = np.array([[0, 0, 0], [h, 0, -h], [h, 1, -h], [0, 1, 0]], float)
    ua = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], float)
    ub = ua + [1, 0]
    tris = np.concatenate([pa[[[0, 1, 2], [0, 2, 3]]], pb[[[0, 1, 2], [0, 2, 3]]]])
    uvs = np.concatenate([ua[[[0, 1, 2], [0, 2, 3]]], ub[[[0, 1, 2], [0, 2, 3]]]])
    normals = np.zeros_like(tris)
    normals[...] = [0.0, 0.0, 1.0]  # one shared smooth normal, so the crease corners weld
    tc = tx.corner_tangents(tris, normals, uvs)
    face = tx.triangle_tangents(tris, uvs)
    np.testing.assert_allclose(face[:2, :3], [[1, 0, 0]] * 2, atol=1e-9)
    np.testing.assert_allclose(face[2:, :3], [[h, 0, -h]] * 2, atol=1e-9)
    # crease corner (0, 0, 0): angles 90 (A, tri 0 corner 1) and 90 (B, tri 2 corner 0)
    m = np.array([1 + h, 0, -h])
    np.testing.assert_allclose(tc[0, 1, :3], m / np.linalg.norm(m), atol=1e-6)
    np.testing.assert_allclose(tc[2, 0, :3], m / np.linalg.norm(m), atol=1e-6)
    # crease corner (0, 1, 0): 45 + 45 (both triangles of A) and 90 (the second of B): the same
    np.testing.assert_allclose(tc[0, 2, :3], m / np.linalg.norm(m), atol=1e-6)
    # an outer corner keeps its face's tangent; handedness is the face's
    np.testing.assert_allclose(tc[0, 0, :3], [1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(tc[..., 3], np.repeat(face[:, 3:4], 3, axis=1))


# ---------------------------------------------------------------------------------------------
# assets
# ---------------------------------------------------------------------------------------------
def _image(rgb: np.ndarray) -> Image.Image:
    return Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8), "RGB")


def _uniform(rgb, n=4) -> Image.Image:
    return _image(np.broadcast_to(np.asarray(rgb, np.uint8), (n, n, 3)))


def _checker(n: int, cell: int = 1) -> np.ndarray:
    """(n, n, 3) uint8 checkerboard of cells ``cell`` texels wide; texel (0, 0) white."""
    j, i = np.indices((n, n)) // cell
    return np.repeat((((i + j) % 2 == 0) * 255).astype(np.uint8)[:, :, None], 3, axis=2)


def write_glb(path, vertices, faces, uv_gltf, **material) -> str:
    """A one-mesh GLB with a PBR material; UVs in glTF's convention (trimesh keeps v up)."""
    uv_gl = np.asarray(uv_gltf, float).copy()
    uv_gl[:, 1] = 1.0 - uv_gl[:, 1]
    mesh = trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces),
                           visual=trimesh.visual.TextureVisuals(uv=uv_gl, material=PBRMaterial(**material)),
                           process=False)
    mesh.export(str(path))
    return str(path)


QUAD_V = [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]  # z = 0, facing +z
QUAD_F = [[0, 1, 2], [0, 2, 3]]
QUAD_UV = [[0, 1], [1, 1], [1, 0], [0, 0]]  # u = (x + 1) / 2, v = (1 - y) / 2
CAMERA = {"position": [0.0, 0.0, 3.0], "look_at": [0.0, 0.0, 0.0], "fov_y": 45.0, "width": 64,
          "height": 48}


def run_gbuffer(device, scene):
    passes = {"gbuffer": GBufferPass()}
    w, h = scene.camera.width, scene.camera.height
    features = scene_features(scene, 0.3).as_dict()
    stage = DeviceStage(device, scene, build_bvh(scene.triangles), passes, ["gbuffer"], w, h,
                        settings=None, features=features)
    cam = CameraMatrices.from_camera(scene.camera)
    ev = stage.run("gbuffer", [stage.set_camera(cam)])
    cl.wait_for_events(stage.read([p.name for p in GBufferPass.outputs], [ev]))
    return stage.host, cam


def _quad_scene(tmp_path, name="quad.glb", uv=QUAD_UV, camera=CAMERA, **material):
    path = write_glb(tmp_path / name, QUAD_V, QUAD_F, uv, **material)
    return scene_from_dict({"camera": camera, "objects": [{"mesh": name}]}, "test", tmp_path)


def _quad_uv(position):
    """The analytic UV of a point of the quad (QUAD_UV's mapping)."""
    return (position[0] + 1.0) / 2.0, (1.0 - position[1]) / 2.0


# ---------------------------------------------------------------------------------------------
# the G-buffer
# ---------------------------------------------------------------------------------------------
def test_untextured_scene_builds_no_texture_code(tmp_path):
    plain = scene_from_dict({"objects": [{"mesh": "box"}]})
    assert not scene_features(plain, 0.3).textures
    assert GBufferPass().defines(scene_features(plain, 0.3).as_dict())["HAS_TEXTURES"] is False
    textured = _quad_scene(tmp_path, baseColorTexture=_image(_checker(8)))
    assert scene_features(textured, 0.3).textures
    assert GBufferPass().defines(scene_features(textured, 0.3).as_dict())["HAS_TEXTURES"] is True


def test_checkerboard_texels_land_where_the_uv_mapping_says(device, tmp_path):
    checker = _checker(8)
    scene = _quad_scene(tmp_path, baseColorTexture=_image(checker))
    img, cam = run_gbuffer(device, scene)
    hit = np.isfinite(img["depth"])
    assert hit.sum() > 0.3 * hit.size
    u, v = _quad_uv(img["position"][:, hit])
    # magnified (about 5 pixels a texel): level 0, bilinear; 0 and 1 are exact in sRGB
    level0 = checker.astype(np.float32)[:, :, :3] / 255.0
    ref = tx.bilinear(np.concatenate([level0, np.ones((8, 8, 1))], axis=2), u, v)[:, :3]
    # uv from float32 positions (~1e-6) times the largest slope (8 per uv unit)
    np.testing.assert_allclose(img["albedo"][:, hit].T, ref, atol=HALF_TOL)
    # and near texel centres, the texel itself: white where (i + j) is even
    ti, tj = u * 8, v * 8
    centre = (np.abs(ti - np.floor(ti) - 0.5) < 0.15) & (np.abs(tj - np.floor(tj) - 0.5) < 0.15)
    assert centre.sum() >= 20
    white = ((np.floor(ti) + np.floor(tj)) % 2 == 0)[centre]
    a = img["albedo"][0, hit][centre]
    assert (a[white] > 0.75).all() and (a[~white] < 0.25).all()


def test_srgb_base_colour_factor_and_metallic_roughness_split(device, tmp_path):
    scene = _quad_scene(
        tmp_path,
        baseColorTexture=_uniform((128, 64, 255)), baseColorFactor=[128, 255, 255, 255],
        metallicRoughnessTexture=_uniform((255, 64, 200)), roughnessFactor=0.5, metallicFactor=0.8,
        occlusionTexture=_uniform((100, 0, 0)),
    )
    img, _ = run_gbuffer(device, scene)
    hit = np.isfinite(img["depth"])
    expected = tx.srgb_to_linear(np.array([128, 64, 255]) / 255.0) * np.array([128 / 255, 1, 1])
    np.testing.assert_allclose(img["albedo"][:, hit].T, np.broadcast_to(expected, (hit.sum(), 3)),
                               rtol=HALF_TOL, atol=1e-6)
    # orm: occlusion = R of the occlusion map (strength 1), roughness = G x factor, metalness =
    # B x factor; the metallic-roughness map's R is not used
    orm = np.array([100 / 255, 0.5 * 64 / 255, 0.8 * 200 / 255])
    np.testing.assert_allclose(img["orm"][:, hit].T, np.broadcast_to(orm, (hit.sum(), 3)), atol=HALF_TOL)


@pytest.mark.parametrize("mapping", ["u_right", "u_down"])
def test_normal_map_tilts_the_normal_in_the_tangent_frame(device, tmp_path, mapping):
    texel = np.array([200, 128, 230]) / 255.0
    if mapping == "u_right":  # T = dP/du = +x, B = -dP/dv = +y
        uv, t, b = QUAD_UV, np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    else:  # u = (1 - y) / 2, v = (1 - x) / 2: T = -y, B = -dP/dv = +x (the same handedness)
        uv, t, b = [[1, 1], [1, 0], [0, 0], [0, 1]], np.array([0, -1.0, 0]), np.array([1.0, 0, 0])
    scene = _quad_scene(tmp_path, uv=uv, normalTexture=_uniform((200, 128, 230)))
    img, _ = run_gbuffer(device, scene)
    hit = np.isfinite(img["depth"])
    m = 2 * texel - 1
    n = m[0] * t + m[1] * b + m[2] * np.array([0, 0, 1.0])
    n /= np.linalg.norm(n)
    # half-rounded texel (2 x 4.9e-4 in [-1, 1]) through a normalisation
    np.testing.assert_allclose(img["normal"][:, hit].T, np.broadcast_to(n, (hit.sum(), 3)), atol=2e-3)
    assert n[0 if mapping == "u_right" else 1] != 0  # the map really tilts it
    # the reference function agrees with the hand-made frame
    np.testing.assert_allclose(tx.perturb_normal([0, 0, 1.0], t, 1.0, texel, 1.0), n, atol=1e-12)


def test_mip_level_grows_with_distance(device, tmp_path):
    """A ground plane tiled with a one-texel checkerboard: level 0 alternates 0 and 1, every
    coarser level is 0.5, so the albedo shows which level each pixel read. The kernel must
    match the ray-cone level (numpy) pixel by pixel, and that level must rise with distance."""
    n, tiles, size = 16, 8, 20.0
    v = [[-10, 0, -20], [-10, 0, 0], [10, 0, 0], [10, 0, -20]]
    f = [[0, 1, 2], [0, 2, 3]]  # counter-clockwise seen from +Y
    uv = [[(p[0] + 10) / size * tiles, (p[2] + 20) / size * tiles] for p in v]
    write_glb(tmp_path / "ground.glb", v, f, uv, baseColorTexture=_image(_checker(n)))
    cam_d = {"position": [0.0, 1.0, 0.5], "look_at": [0.0, 0.0, -8.0], "fov_y": 50.0, "width": 64,
             "height": 48, "far": 100.0}
    scene = scene_from_dict({"camera": cam_d, "objects": [{"mesh": "ground.glb"}]}, "test", tmp_path)
    img, cam = run_gbuffer(device, scene)
    hit = np.isfinite(img["depth"])
    p = img["position"][:, hit].T.astype(np.float64)
    u, vv = (p[:, 0] + 10) / size * tiles, (p[:, 2] + 20) / size * tiles
    r = p - np.asarray(cam_d["position"])
    dist = np.linalg.norm(r, axis=1)
    bias = 0.5 * math.log2((tiles / size) ** 2)  # uv area / world area
    lod = tx.ray_cone_lod(bias, (n, n), dist, r[:, 1] / dist, tx.cone_spread_angle(50.0, 48))
    assert lod.min() < 0.0 and lod.max() > 3.0  # the plane spans magnified to minified
    levels = tx.mip_chain(np.concatenate([_checker(n) / 255.0, np.ones((n, n, 1))], axis=2).astype(np.float32))
    ref = tx.trilinear(levels, u, vv, lod)[:, 0]
    # lod from float32 distances (~1e-6 relative, so ~1e-5 levels) x at most 0.5 a level,
    # uv x 16 texels a uv unit: both far below the half-float rounding
    np.testing.assert_allclose(img["albedo"][0, hit], ref, atol=2 * HALF_TOL)
    # the level rises with distance, and far pixels blur towards 0.5 (bilinear lookups of a
    # one-texel checker at level 0 average a contrast of about 0.125 over random positions)
    assert np.corrcoef(np.log(dist), lod)[0, 1] > 0.95
    contrast = np.abs(img["albedo"][0, hit] - 0.5)
    near, far = dist < np.quantile(dist, 0.2), dist > np.quantile(dist, 0.8)
    assert contrast[near].mean() > 0.1 and contrast[far].mean() < 0.02


def test_alpha_mask_cuts_out_texels(device, tmp_path):
    """A quad whose base colour alpha is 0 on its left half (u < 0.5) and 1 on the right,
    alphaMode MASK, in front of a wall at z = -1: primary rays pass through the left half."""
    rgba = np.full((8, 8, 4), 255, np.uint8)
    rgba[:, :4, 3] = 0
    path = write_glb(tmp_path / "cut.glb", QUAD_V, QUAD_F, QUAD_UV, alphaMode="MASK", alphaCutoff=0.5,
                     baseColorTexture=Image.fromarray(rgba, "RGBA"))
    scene = scene_from_dict({"camera": CAMERA, "objects": [
        {"mesh": "cut.glb"},
        {"mesh": "plane", "size": [20.0, 20.0], "rotate": [90.0, 0.0, 0.0], "translate": [0.0, 0.0, -1.0]},
    ]}, "test", tmp_path)
    features = scene_features(scene, 0.3)
    assert features.alpha_mask and GBufferPass().defines(features.as_dict())["BVH_ALPHA"] is True
    img, cam = run_gbuffer(device, scene)
    d = cam.primary_directions()
    # where each ray crosses the quad's plane z = 0 (camera at z = 3, d has view z = -1)
    t0 = -cam.position[2] / d[..., 2]
    x, y = cam.position[0] + t0 * d[..., 0], cam.position[1] + t0 * d[..., 1]
    u = (x + 1) / 2
    on_quad = np.abs(y) < 0.95
    # bilinear alpha falls from 1 to 0 between the centres of texels 3 and 4 (u 7/16..9/16)
    cut = on_quad & (u > 0.05) & (u < 7 / 16 - 0.02)
    kept = on_quad & (u > 9 / 16 + 0.02) & (u < 0.95)
    assert cut.sum() > 50 and kept.sum() > 50
    np.testing.assert_allclose(img["depth"][kept], 3.0, rtol=1e-5)
    np.testing.assert_allclose(img["depth"][cut], 4.0, rtol=1e-5)  # the wall behind
    assert (img["material"][cut] != img["material"][kept][0]).all()


def test_emission_texture_times_factor_reaches_the_beauty(device, tmp_path):
    """An emissive quad in the dark (no lights, black environment): the emission image is
    emissiveFactor x the sRGB-decoded emissive texture; the lighting adds it to direct (which
    the SSR reuses), and the beauty is exactly that."""
    from ssr_cl.renderer import SingleDeviceRenderer
    from ssr_cl.settings import RenderSettings

    path = write_glb(tmp_path / "glow.glb", QUAD_V, QUAD_F, QUAD_UV, emissiveFactor=[1.0, 0.5, 0.25],
                     emissiveTexture=_uniform((200, 100, 255)), roughnessFactor=1.0)
    scene = scene_from_dict({"camera": CAMERA, "environment": {"color": [0.0, 0.0, 0.0]},
                             "objects": [{"mesh": "glow.glb"}]}, "test", tmp_path)
    assert scene_features(scene, 0.3).emission
    frame = SingleDeviceRenderer(device, scene, RenderSettings()).render()
    hit = np.isfinite(frame.images["depth"])
    expected = tx.srgb_to_linear(np.array([200, 100, 255]) / 255.0) * [1.0, 0.5, 0.25]
    np.testing.assert_allclose(frame.images["emission"][:, hit].T,
                               np.broadcast_to(expected, (hit.sum(), 3)), rtol=HALF_TOL, atol=1e-6)
    assert (frame.images["emission"][:, ~hit] == 0).all()
    # no light and a black environment: direct is the emission alone, and so is the beauty
    np.testing.assert_allclose(frame.images["direct"][:, hit].T,
                               np.broadcast_to(expected, (hit.sum(), 3)), rtol=HALF_TOL, atol=1e-6)
    np.testing.assert_allclose(frame.images["beauty"][:3, hit].T,
                               np.broadcast_to(expected, (hit.sum(), 3)), rtol=HALF_TOL, atol=1e-6)


def patch_glb(path, change) -> None:
    """Rewrite the JSON chunk of a GLB: ``change(header)`` edits the dict in place."""
    import json
    import struct

    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    header = json.loads(data[20:20 + n])
    change(header)
    js = json.dumps(header).encode()
    js += b" " * (-len(js) % 4)
    rest = data[20 + n:]
    body = struct.pack("<I4s", len(js), b"JSON") + js + rest
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)


def test_gltf_sampler_wrap_texture_transform_scale_and_strength(device, tmp_path):
    """What trimesh drops, read from the JSON: a mirrored-repeat sampler and a
    KHR_texture_transform (offset 0.25, 0; scale 2) on the base colour, normalTexture.scale
    0.5 and occlusionTexture.strength 0.5."""
    checker = _checker(8)
    path = tmp_path / "extras.glb"
    write_glb(path, QUAD_V, QUAD_F, QUAD_UV, baseColorTexture=_image(checker),
              normalTexture=_uniform((200, 128, 230)), occlusionTexture=_uniform((100, 0, 0)),
              name="extras")

    def change(h):
        h.setdefault("samplers", []).append({"wrapS": 33648, "wrapT": 33648})
        mat = h["materials"][0]
        base = mat["pbrMetallicRoughness"]["baseColorTexture"]
        h["textures"][base["index"]] = dict(h["textures"][base["index"]], sampler=len(h["samplers"]) - 1)
        base["extensions"] = {"KHR_texture_transform": {"offset": [0.25, 0.0], "scale": [2.0, 2.0]}}
        mat["normalTexture"]["scale"] = 0.5
        mat["occlusionTexture"]["strength"] = 0.5
        h["extensionsUsed"] = sorted(set(h.get("extensionsUsed", [])) | {"KHR_texture_transform"})

    patch_glb(path, change)
    scene = scene_from_dict({"camera": CAMERA, "objects": [{"mesh": "extras.glb"}]}, "test", tmp_path)
    maps = scene.materials[0].maps
    assert maps.base_color.wrap == (tx.MIRROR, tx.MIRROR) and maps.normal.wrap == (tx.REPEAT, tx.REPEAT)
    img, _ = run_gbuffer(device, scene)
    hit = np.isfinite(img["depth"])
    u, v = _quad_uv(img["position"][:, hit])
    level0 = np.concatenate([checker / 255.0, np.ones((8, 8, 1))], axis=2)
    # uv' = 2 uv + (0.25, 0) spans [0.25, 2.25] x [0, 2]: mirrored beyond 1; 2.5 pixels a
    # texel is still magnified (level 0)
    ref = tx.bilinear(level0, 2 * u + 0.25, 2 * v, (tx.MIRROR, tx.MIRROR))[:, :3]
    np.testing.assert_allclose(img["albedo"][:, hit].T, ref, atol=2 * HALF_TOL)
    assert not np.allclose(ref, tx.bilinear(level0, 2 * u + 0.25, 2 * v)[:, :3], atol=0.1)  # repeat differs
    m = 2 * np.array([200, 128, 230]) / 255.0 - 1
    n = np.array([0.5 * m[0], 0.5 * m[1], m[2]])
    n /= np.linalg.norm(n)
    np.testing.assert_allclose(img["normal"][:, hit].T, np.broadcast_to(n, (hit.sum(), 3)), atol=2e-3)
    np.testing.assert_allclose(img["orm"][0, hit], 1 + 0.5 * (100 / 255 - 1), atol=HALF_TOL)


def test_obj_mtl_map_kd_is_the_base_colour(device, tmp_path):
    """OBJ/MTL through trimesh: map_Kd is the base colour texture (sRGB decoded); OBJ's vt has
    v up the image, so vt (0, 0) at the quad's lower-left corner puts texel row 0 at its top."""
    checker = _checker(8)
    _image(checker).save(tmp_path / "checker.png")
    (tmp_path / "quad.mtl").write_text("newmtl checker\nKd 1 1 1\nmap_Kd checker.png\n")
    (tmp_path / "quad.obj").write_text(
        "mtllib quad.mtl\nv -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nusemtl checker\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")
    scene = scene_from_dict({"camera": CAMERA, "objects": [{"mesh": "quad.obj"}]}, "test", tmp_path)
    assert scene.materials[0].maps.base_color is not None
    img, _ = run_gbuffer(device, scene)
    hit = np.isfinite(img["depth"])
    u, v = _quad_uv(img["position"][:, hit])
    level0 = np.concatenate([checker / 255.0, np.ones((8, 8, 1))], axis=2)
    np.testing.assert_allclose(img["albedo"][:, hit].T, tx.bilinear(level0, u, v)[:, :3], atol=HALF_TOL)


def test_alpha_mask_lets_shadow_rays_through(device, tmp_path):
    """The masked quad (left half cut out) lies flat 1 m above a floor; a directional light
    comes in at 45 degrees from +x, so the kept half's shadow falls on x in [-1, 0] (seen from
    above through the cut half) and the cut half's would fall on x in [-2, -1], which stays lit.
    Black environment: a shadowed pixel has no light at all."""
    from ssr_cl.renderer import SingleDeviceRenderer
    from ssr_cl.settings import RenderSettings

    rgba = np.full((8, 8, 4), 255, np.uint8)
    rgba[:, :4, 3] = 0
    write_glb(tmp_path / "cut.glb", QUAD_V, QUAD_F, QUAD_UV, alphaMode="MASK", alphaCutoff=0.5,
              baseColorTexture=Image.fromarray(rgba, "RGBA"))
    scene = scene_from_dict({
        "camera": {"position": [-0.5, 6.0, 0.0], "look_at": [-0.5, 0.0, 0.0], "up": [0.0, 0.0, -1.0],
                   "fov_y": 40.0, "width": 64, "height": 48},
        "environment": {"color": [0.0, 0.0, 0.0]},
        "lights": [{"type": "directional", "direction": [-1.0, -1.0, 0.0], "intensity": 2.0, "shadows": True}],
        "materials": [{"name": "floor", "roughness": 0.9}],
        "objects": [{"mesh": "cut.glb", "rotate": [-90.0, 0.0, 0.0], "translate": [0.0, 1.0, 0.0]},
                    {"mesh": "plane", "size": [20.0, 20.0], "material": "floor"}],
    }, "test", tmp_path)
    frame = SingleDeviceRenderer(device, scene, RenderSettings(reference=True)).render()
    img = frame.images
    y, x = img["position"][1], img["position"][0]
    on_floor = np.isfinite(img["depth"]) & (np.abs(y) < 1e-3) & (np.abs(img["position"][2]) < 0.9)
    under_kept_shadow = on_floor & (x > -0.9) & (x < -0.1)  # seen through the cut half
    under_cut_shadow = on_floor & (x > -1.9) & (x < -1.1)
    assert under_kept_shadow.sum() > 20 and under_cut_shadow.sum() > 20
    assert (img["direct"][:, under_kept_shadow] == 0).all()
    assert (img["direct"][:, under_cut_shadow] > 0.05).all()
    for name in ("beauty", "ref"):
        assert np.isfinite(img[name]).all()


def test_memory_estimate_counts_the_texture_store(tmp_path):
    from ssr_cl.geometry import pack_surface
    from ssr_cl.memory import texture_bytes

    scene = _quad_scene(tmp_path, baseColorTexture=_image(np.zeros((3, 17, 3), np.uint8)),
                        normalTexture=_uniform((128, 128, 255), n=8))
    packed = pack_surface(scene, build_bvh(scene.triangles))
    assert texture_bytes(scene) == sum(a.nbytes for a in packed.values())
    plain = scene_from_dict({"objects": [{"mesh": "box"}]})
    packed = pack_surface(plain, build_bvh(plain.triangles))  # placeholders and the map table
    assert texture_bytes(plain) == sum(a.nbytes for a in packed.values())


def test_reference_reflects_textured_emission_where_the_mirror_says(device, tmp_path):
    """A mirror floor reflects a vertical quad at z = -2 with an emissive checkerboard, in the
    dark: the reference's reflected radiance is the emission at the UV where the mirrored ray
    meets the quad (magnified: level 0), found here by reflecting the camera in the floor."""
    from ssr_cl.renderer import SingleDeviceRenderer
    from ssr_cl.settings import RenderSettings

    checker = _checker(8)
    v = [[-1, 0.2, -2], [1, 0.2, -2], [1, 2.2, -2], [-1, 2.2, -2]]  # facing +z
    write_glb(tmp_path / "wall.glb", v, QUAD_F, QUAD_UV, emissiveFactor=[1.0, 1.0, 1.0],
              emissiveTexture=_image(checker), roughnessFactor=1.0)
    cam = {"position": [0.0, 1.0, 3.0], "look_at": [0.0, 0.0, -1.0], "fov_y": 45.0, "width": 64, "height": 48}
    scene = scene_from_dict({
        "camera": cam, "environment": {"color": [0.0, 0.0, 0.0]},
        "materials": [{"name": "mirror", "base_color": [1.0, 1.0, 1.0], "roughness": 0.0, "metalness": 1.0}],
        "objects": [{"mesh": "wall.glb"}, {"mesh": "plane", "size": [20.0, 20.0], "material": "mirror"}],
    }, "test", tmp_path)
    img = SingleDeviceRenderer(device, scene, RenderSettings(reference=True)).render().images
    p = img["position"]
    floor = np.isfinite(img["depth"]) & (np.abs(p[1]) < 1e-4)
    # the reflected ray from floor point P leaves along P - (camera mirrored in y = 0)
    eye_m = np.array([0.0, -1.0, 3.0])
    d = p[:, floor].T.astype(np.float64) - eye_m
    t = (-2.0 - p[2, floor]) / d[:, 2]
    q = p[:, floor].T + t[:, None] * d
    u, vv = (q[:, 0] + 1) / 2, (2.2 - q[:, 1]) / 2  # QUAD_UV's mapping of this quad
    on_wall = (u > 0.02) & (u < 0.98) & (vv > 0.02) & (vv < 0.98)
    assert on_wall.sum() > 50
    level0 = np.concatenate([checker / 255.0, np.ones((8, 8, 1))], axis=2)
    expected = tx.bilinear(level0, u[on_wall], vv[on_wall])[:, :3]
    got = img["ref"][:3, floor].T[on_wall]
    np.testing.assert_allclose(got, expected, atol=5e-3)  # half texels, float32 ray hits
    assert expected.min() < 0.1 and expected.max() > 0.9  # both colours of the checker
