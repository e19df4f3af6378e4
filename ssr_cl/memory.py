"""What a render will allocate, estimated before anything is, and the check that it fits.

``estimate_bytes(scene, settings, width, height)`` adds up, from the passes' declared ports
(``Port.nbytes``), what ``DeviceStage`` and ``transfer.Staging`` will allocate for this scene at this
size, per role:

- device buffers: one per port used by the passes placed on the role's device (at least 4
  bytes each, as ``passes.base.allocate``), the camera struct, and on the main device the
  scene geometry of ``geometry.upload_scene`` (corners and corner normals as float4, material
  and original index per triangle, 32 bytes a material, and at most ``2T - 1`` BVH nodes of
  32 bytes: the node count is only known after the build, so this is its bound);
- host memory: the stage's reused read-back array per port, the staging slots of a hybrid run
  (2 slots of every crossing image), and 4 sets of the images read back (the ``--aov``
  groups: the read-back ring of a sequence, ``frames.ring_slots`` for the default 2 writers).

``check_fits(device_info, estimate, role=None)`` raises ``DeviceError`` ("needs X GiB on
<device>, which has Y GiB (max allocation Z GiB)") when the device's global memory cannot hold
the role's buffers, or one buffer is larger than its maximum allocation; on a device that
shares memory with the host (CPUs, integrated GPUs) the host arrays count too. It then
raises ``UsageError`` when a buffer has 2^31 elements or more, which the kernels' 32-bit
indices cannot address. ``check_roles(roles, estimate)`` applies it to the devices of a
schedule (both roles summed when they are one device). The schedules in ``ssr_cl.pipeline``
call it first thing, before any OpenCL object is made.
"""

from __future__ import annotations

from ssr_cl.camera import CAMERA_DTYPE
from ssr_cl.errors import DeviceError, UsageError
from ssr_cl.geometry import MATERIAL_FLOATS

GIB = float(2**30)
MAX_ELEMENTS = 2**31 - 1  # kernels index buffers with int
STAGING_SLOTS = 2  # transfer.Staging
FRAME_COPIES = 4  # the read-back ring of a sequence: frames.ring_slots(2 writers, queue depth 1)
NODE_BYTES = 32  # bvh.NODE_DTYPE


def geometry_bytes(n_triangles: int, n_materials: int) -> int:
    """Upper bound of ``geometry.upload_scene``'s buffers for a scene of this size."""
    t = int(n_triangles)
    corners = 3 * t * 16  # float4 corners
    normals = 3 * t * 16  # float4 corner normals
    per_tri = 2 * t * 4  # tri_material, tri_prim (int32)
    materials = int(n_materials) * MATERIAL_FLOATS * 4
    nodes = max(2 * t - 1, 1) * NODE_BYTES
    return corners + normals + per_tri + materials + nodes


def texture_bytes(scene) -> int:
    """``geometry.pack_surface``'s buffers: UVs and corner tangents (80 bytes a triangle), the map
    table, and every texture's mip chain (``textures.mip_chain``'s sizes) as RGBA float16
    (8 bytes a texel); without textures its placeholders and the map table."""
    from ssr_cl.geometry import MAPS_FLOATS
    from ssr_cl.textures import MAX_LEVELS, TEX_INFO_INTS

    textures = getattr(scene, "textures", ())
    maps = 4 * MAPS_FLOATS * max(len(scene.materials), 1)
    if not textures or getattr(scene, "uvs", None) is None:
        return 16 + 16 + 8 + 16 + maps  # tri_uv, tri_tangent, texels, tex_info placeholders
    texels = 0
    for t in textures:
        w, h = t.size
        for _ in range(MAX_LEVELS):
            texels += w * h
            if max(w, h) == 1:
                break
            w, h = max(w // 2, 1), max(h // 2, 1)
    return 80 * int(scene.n_triangles) + maps + 4 * TEX_INFO_INTS * len(textures) + 8 * texels


def _buffer_bytes(port, width: int, height: int) -> int:
    return max(port.nbytes(width, height), 4)


def _mode(settings) -> str:
    return "hybrid" if getattr(settings, "mode", "single") == "hybrid" else "single"


def estimate_bytes(scene, settings, width: int, height: int, mode: str | None = None) -> dict:
    """Bytes a render of ``scene`` at ``width x height`` will allocate (see the module doc).

    Returns ``{"mode", "width", "height", "images" (bytes per port), "geometry", "roles":
    {role: {"device", "host", "largest", "largest_name", "passes"}}, "staging",
    "device_bytes" (all roles summed: what one device holding both needs), "host_bytes",
    "largest_buffer", "largest_name", "max_elements"}``.
    """
    from ssr_cl.graph.placement import policy_placement
    from ssr_cl.renderer import build_passes, compile_for, read_back_images

    mode = mode or _mode(settings)
    width, height = int(width), int(height)
    passes = build_passes(scene, settings)
    wanted = read_back_images(passes, settings)
    plan = compile_for(passes, settings, policy_placement(mode == "hybrid", getattr(settings, "placement", {})))
    ports = {}
    for obj in passes.values():
        for p in (*obj.inputs, *obj.outputs):
            ports.setdefault(p.name, p)
    images = {name: _buffer_bytes(p, width, height) for name, p in ports.items()}
    geometry = geometry_bytes(scene.n_triangles, len(scene.materials)) + texture_bytes(scene)
    camera = CAMERA_DTYPE.itemsize

    roles = {}
    for role in plan.device_keys:  # "main", "ssr" and any --place device
        names = [n for n in plan.passes if plan.devices.get(n, "main") == role]
        if not names:
            continue
        used = sorted({p.name for n in names for p in (*passes[n].inputs, *passes[n].outputs)})
        traces = any(getattr(passes[n], "needs_geometry", False) for n in names)
        device = sum(images[n] for n in used) + camera + (geometry if traces else 0)
        sizes = {n: images[n] for n in used}
        if traces:
            sizes["triangle corners"] = 3 * scene.n_triangles * 16
        largest_name = max(sizes, key=sizes.get)
        largest = sizes[largest_name]
        roles[role] = {"device": device, "host": sum(images[n] for n in used), "largest": largest,
                       "largest_name": largest_name, "passes": names}

    staging = 0
    if mode == "hybrid":
        staging = STAGING_SLOTS * sum(images[t.image] for t in plan.transfers)
    frames = FRAME_COPIES * sum(images[w] for w in wanted)
    host = sum(r["host"] for r in roles.values()) + staging + frames
    largest_role = max(roles.values(), key=lambda r: r["largest"])
    max_elements = max(p.channels * width * height for p in ports.values())
    return {
        "mode": mode, "width": width, "height": height, "images": images, "geometry": geometry,
        "roles": roles, "staging": staging, "frames": frames,
        "device_bytes": sum(r["device"] for r in roles.values()),
        "host_bytes": host,
        "largest_buffer": largest_role["largest"], "largest_name": largest_role["largest_name"],
        "max_elements": max_elements,
    }


def _gib(n: float) -> str:
    g = n / GIB
    return f"{g:.3g}" if g < 10 else f"{g:.1f}"


def check_fits(device_info, estimate: dict, role: str | None = None) -> None:
    """Raise ``DeviceError`` when ``estimate`` (of ``role``, or of every role when None) does
    not fit ``device_info`` (a ``devices.DeviceInfo``), ``UsageError`` when a buffer is beyond
    the kernels' 32-bit indexing. Devices that report no memory size (fakes) pass the memory
    test."""
    roles = estimate["roles"]
    chosen = [roles[role]] if role is not None and role in roles else list(roles.values())
    need = sum(r["device"] for r in chosen)
    largest = max((r["largest"] for r in chosen), default=0)
    largest_name = max(chosen, key=lambda r: r["largest"])["largest_name"] if chosen else ""
    shares_host = bool(getattr(device_info, "host_unified_memory", False))
    if shares_host:
        need += estimate["host_bytes"] if role in (None, "main") else sum(r["host"] for r in chosen)
    total = int(getattr(device_info, "global_mem", 0) or 0)
    max_alloc = int(getattr(device_info, "max_alloc", 0) or 0)
    label = getattr(device_info, "label", str(device_info))
    size = f"{estimate['width']}x{estimate['height']}"
    too_much = total > 0 and need > total
    too_big = max_alloc > 0 and largest > max_alloc
    if too_much or too_big:
        what = " (device buffers and host arrays, which share its memory)" if shares_host else ""
        why = (f"; its largest buffer, {largest_name}, is {_gib(largest)} GiB" if too_big and not too_much
               else "")
        raise DeviceError(
            f"a {size} {estimate['mode']} render needs {_gib(need)} GiB{what} on {label}, which has "
            f"{_gib(total)} GiB (max allocation {_gib(max_alloc)} GiB){why}; render a smaller image"
        )
    if estimate["max_elements"] > MAX_ELEMENTS:
        raise UsageError(
            f"{size}: an image of {estimate['max_elements']} values is beyond the kernels' 32-bit "
            f"indexing (at most {MAX_ELEMENTS}); render a smaller image"
        )


def check_roles(roles, estimate: dict) -> None:
    """``check_fits`` on the devices of ``roles`` (a ``devices.Roles``): each device checks the
    roles (device keys) placed on it, added up where two share one device (two contexts)."""
    if len(estimate["roles"]) == 1:
        check_fits(roles.main, estimate, None)
        return
    by_device: dict[str, list[str]] = {}
    infos = {}
    for key in estimate["roles"]:
        info = roles.device_of(key)
        by_device.setdefault(info.index, []).append(key)
        infos[info.index] = info
    for index, keys in by_device.items():
        if len(keys) == len(estimate["roles"]):
            check_fits(infos[index], estimate, None)
        else:
            for key in keys:
                check_fits(infos[index], estimate, key)


def estimate_for_schedule(scene, settings, mode: str) -> dict:
    """The estimate of ``scene`` at its camera size for a ``mode`` schedule."""
    return estimate_bytes(scene, settings, scene.camera.width, scene.camera.height, mode=mode)


def describe(estimate: dict) -> str:
    """One line: device and host GiB by role (for ``-v``)."""
    parts = [f"{role} device {_gib(r['device'])} GiB" for role, r in estimate["roles"].items()]
    return ", ".join(parts) + f", host {_gib(estimate['host_bytes'])} GiB"
