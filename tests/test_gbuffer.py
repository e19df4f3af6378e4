"""The G-buffer kernel against independent references: trimesh's own ray casting on bundled
scenes, and analytic depth of a plane and a box."""

from pathlib import Path

import numpy as np
import pytest
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from ssr_cl.bvh import build_bvh
from ssr_cl.camera import CameraMatrices
from ssr_cl.stage import DeviceStage
from ssr_cl.passes.gbuffer import GBufferPass
from ssr_cl.scene import load_scene, scene_from_dict

SCENES = Path(__file__).resolve().parent.parent / "scenes"


def run_gbuffer(device, scene):
    """The G-buffer pass alone on ``device``; returns host images by port name."""
    passes = {"gbuffer": GBufferPass()}
    w, h = scene.camera.width, scene.camera.height
    stage = DeviceStage(device, scene, build_bvh(scene.triangles), passes, ["gbuffer"], w, h,
                        settings=None)
    cam = CameraMatrices.from_camera(scene.camera)
    ev = stage.run("gbuffer", [stage.set_camera(cam)])
    import pyopencl as cl
    cl.wait_for_events(stage.read([p.name for p in GBufferPass.outputs], [ev]))
    return stage.host, cam


def trimesh_reference(scene, cam):
    """First hits of the primary rays by trimesh's numpy ray caster (float64)."""
    tris = scene.triangles.astype(np.float64)
    mesh = trimesh.Trimesh(vertices=tris.reshape(-1, 3), faces=np.arange(len(tris) * 3).reshape(-1, 3),
                           process=False)
    dirs = cam.primary_directions().reshape(-1, 3)
    origins = np.broadcast_to(cam.position, dirs.shape)
    unit = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    tri, ray, loc = RayMeshIntersector(mesh).intersects_id(origins, unit, multiple_hits=False,
                                                            return_locations=True)
    depth = np.full(len(dirs), np.inf)
    prim = np.full(len(dirs), -1)
    # depth along the view axis = distance along the unit ray / |d| (d has view z = -1)
    dist = np.linalg.norm(loc - origins[ray], axis=1)
    depth[ray] = dist / np.linalg.norm(dirs[ray], axis=1)
    prim[ray] = tri
    near, far = scene.camera.near, scene.camera.far
    outside = (depth < near) | (depth > far)
    depth[outside], prim[outside] = np.inf, -1
    shape = (cam.height, cam.width)
    return depth.reshape(shape), prim.reshape(shape)


@pytest.mark.parametrize("name", ["mirror_floor.toml", "gltf_scene.toml"])
def test_gbuffer_matches_trimesh_ray_casting(device, name):
    scene = load_scene(SCENES / name).with_size(96, 54)
    images, cam = run_gbuffer(device, scene)
    ref_depth, ref_prim = trimesh_reference(scene, cam)
    hit = np.isfinite(ref_depth)
    # coverage: pixels whose ray grazes a silhouette edge may flip between float32 and float64
    assert (np.isfinite(images["depth"]) == hit).mean() > 0.995
    both = hit & np.isfinite(images["depth"]) & (images["prim"] == ref_prim)
    assert both.sum() > 0.97 * hit.sum()  # same triangle except ties on shared edges
    # float32 intersection of rays up to ~20 m: relative depth error well under 1e-4
    np.testing.assert_allclose(images["depth"][both], ref_depth[both], rtol=1e-4)
    # normals: unit length; for flat-shaded triangles equal to the face normal (up to sign of winding)
    n = images["normal"][:, both]
    np.testing.assert_allclose(np.linalg.norm(n, axis=0), 1.0, atol=1e-5)
    # materials are those of the hit triangle
    np.testing.assert_array_equal(images["material"][both], scene.material_ids[ref_prim[both]])
    miss = ~np.isfinite(images["depth"])
    assert (images["material"][miss] == -1).all() and (images["prim"][miss] == -1).all()


def _plane_and_box_scene(w=40, h=30):
    return scene_from_dict({
        "camera": {"position": [0.0, 3.0, 6.0], "look_at": [0.0, 0.0, 0.0], "width": w, "height": h,
                   "fov_y": 50.0},
        "materials": [{"name": "m", "roughness": 0.3}],
        "objects": [
            {"mesh": "plane", "size": [40.0, 40.0], "material": "m"},
            {"mesh": "box", "extents": [1.0, 1.0, 1.0], "translate": [0.0, 0.5, 0.0], "material": "m"},
        ],
    })


def test_analytic_depth_of_plane_and_box(device):
    scene = _plane_and_box_scene()
    images, cam = run_gbuffer(device, scene)
    d = cam.primary_directions()
    o = cam.position
    t_plane = -o[1] / d[..., 1]
    # ray-box slab test in float64 for the unit box [-0.5,0.5]x[0,1]x[-0.5,0.5]
    lo, hi = np.array([-0.5, 0.0, -0.5]), np.array([0.5, 1.0, 0.5])
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - o) / d, (hi - o) / d
    t_near = np.minimum(t0, t1).max(axis=-1)
    t_far = np.maximum(t0, t1).min(axis=-1)
    t_box = np.where((t_near <= t_far) & (t_near > 0), t_near, np.inf)
    on_plane = (o + t_plane[..., None] * d)
    inside = (np.abs(on_plane[..., 0]) <= 20.0) & (np.abs(on_plane[..., 2]) <= 20.0)
    t_plane = np.where((t_plane > 0) & inside, t_plane, np.inf)
    expected = np.minimum(t_plane, t_box)
    expected[expected > scene.camera.far] = np.inf
    clear = np.abs(t_box - t_plane) > 1e-3  # leave out pixels where box and floor meet
    finite = np.isfinite(expected) & clear
    np.testing.assert_allclose(images["depth"][finite], expected[finite], rtol=1e-5)
    assert not np.isfinite(images["depth"][~np.isfinite(expected)]).any()
    # normals: the floor is +Y; the box's top is +Y, its front face +Z
    on_box = np.isfinite(t_box) & clear & (t_box < t_plane)
    top = on_box & np.isclose((o + t_box[..., None] * d)[..., 1], 1.0, atol=1e-6)
    np.testing.assert_allclose(images["normal"][1][top], 1.0, atol=1e-5)
    world = images["position"]
    np.testing.assert_allclose(world[:, finite].T, (o + expected[..., None] * d)[finite], atol=2e-4)


def test_camera_uploads_in_flight_each_reach_the_device_before_their_slot_is_reused(device):
    """More camera uploads queued at once than the stage has pinned host slots, behind a long
    fill, each followed by a read of the device's camera: every read sees its own camera, none
    a later one written into a slot whose upload had not run yet."""
    import pyopencl as cl

    from ssr_cl.camera import CAMERA_DTYPE
    from ssr_cl.fill import fill
    from ssr_cl.stage import CAMERA_SLOTS

    scene = load_scene(SCENES / "mirror_floor.toml").with_size(16, 9)
    stage = DeviceStage(device, scene, build_bvh(scene.triangles), {"gbuffer": GBufferPass()}, ["gbuffer"],
                        16, 9, settings=None)
    n = 3 * CAMERA_SLOTS + 1
    cams = [CameraMatrices.from_camera(scene.camera_at(k, n)) for k in range(n)]
    reads, events = [np.zeros(1, CAMERA_DTYPE) for _ in cams], []
    big = cl.Buffer(stage.queue.context, cl.mem_flags.READ_WRITE, 1 << 27)
    fill(stage.queue, stage.programs, big, np.uint32(7), 1 << 27)  # the uploads queue behind it
    for cam, host in zip(cams, reads):
        events.append(cl.enqueue_copy(stage.queue, host, stage.camera, is_blocking=False,
                                      wait_for=[stage.set_camera(cam)]))
    cl.wait_for_events(events)
    for cam, host in zip(cams, reads):
        assert host.tobytes() == cam.pack().tobytes()
    assert len({r["world_to_view"].tobytes() for r in reads}) == n  # the path's cameras all differ
