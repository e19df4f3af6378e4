"""Lighting pass: direct light and the ambient term of every G-buffer pixel (kernels/lighting.cl).

Inputs ``depth, normal, position, albedo, orm``; output ``direct`` (3 planes, float32), and
with ``pack=True`` the SSR inputs (the pack in the kernel's tail, ``ssr_cl.passes.pack``). The BRDF
and the light loop are in ``kernels/shading.h``; ``ssr_cl.shading_reference`` is the numpy
version used by the tests.

Lights are packed once, at construction, by ``pack_lights``: ``(L, 16)`` float32 rows

==========  ===========================================================================
column      meaning
==========  ===========================================================================
0           type: 0 point (and spot), 1 directional
1..3        position (point and spot lights; 0 for directional)
4..6        unit direction pointing from the light (directional; a spot's axis; 0 for point)
7..9        colour * intensity: radiant intensity of a point light (falls off as 1/d^2),
            irradiance at normal incidence of a directional light
10          1 if the light casts shadow rays, else 0
11, 12      spot cone: angle scale 1 / max(1e-3, cos inner - cos outer) and offset
            -cos outer * scale (0 and 1 for point and directional lights: no cone)
13..15      unused, 0
==========  ===========================================================================

The kernel is built with ``-DN_LIGHTS=<L>`` (the light loop then has a constant trip count and
is unrolled), ``-DLIGHT_TABLE=...`` (up to 16 lights: the table itself as exact hex-float
constants, which fold into the unrolled loop; lights are fixed for a scene, so this builds
once) and ``-DHAS_SHADOWS=1`` only when a light casts shadows; ``features["shadows"] =
False`` turns shadow rays off for a whole render. On CPU devices it is built with
``-DSHADE_LANES=8``: each work-item shades 8 pixels of a row with explicit float8 maths (see
kernels/shading.h for why PoCL needs it), a point light's 8 shadow rays traced from the light
as one packet; ``features["shade_lanes"]`` overrides (1 or 8).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pyopencl as cl

from ssr_cl.graph.images import ports
from ssr_cl.passes.base import PassContext, defined_kernel, forget_defined_kernels, launch
from ssr_cl.passes.pack import packed_ports

LIGHT_FLOATS = 16
LIGHT_TYPES = {"point": 0.0, "spot": 0.0, "directional": 1.0}


def spot_scale_offset(inner: float, outer: float) -> tuple[float, float]:
    """KHR_lights_punctual's cone attenuation terms for cone angles in radians."""
    c_in, c_out = math.cos(inner), math.cos(outer)
    scale = 1.0 / max(1e-3, c_in - c_out)
    return scale, -c_out * scale


def pack_lights(lights) -> np.ndarray:
    """``(L, LIGHT_FLOATS)`` float32 table of the layout in the module docstring.

    ``lights``: objects with ``type`` ('point' | 'spot' | 'directional'), ``position``,
    ``direction`` (pointing from the light; normalised here), ``color``, ``intensity``,
    ``shadows``; spots also ``inner_cone`` and ``outer_cone`` (radians)."""
    table = np.zeros((len(lights), LIGHT_FLOATS), dtype=np.float32)
    for row, light in zip(table, lights):
        if light.type not in LIGHT_TYPES:
            raise ValueError(f"light type {light.type!r}: choose point or directional")
        row[0] = LIGHT_TYPES[light.type]
        row[11], row[12] = 0.0, 1.0  # no cone
        if light.type == "point":
            row[1:4] = np.asarray(light.position, dtype=np.float64)
        elif light.type == "spot":
            row[1:4] = np.asarray(light.position, dtype=np.float64)
            d = np.asarray(light.direction, dtype=np.float64)
            norm = np.linalg.norm(d)
            if not np.isfinite(norm) or norm == 0.0:
                raise ValueError("spot light: direction must be a non-zero vector")
            row[4:7] = d / norm
            row[11], row[12] = spot_scale_offset(float(getattr(light, "inner_cone", 0.0)),
                                                 float(getattr(light, "outer_cone", math.pi / 4)))
        else:
            d = np.asarray(light.direction, dtype=np.float64)
            norm = np.linalg.norm(d)
            if not np.isfinite(norm) or norm == 0.0:
                raise ValueError("directional light: direction must be a non-zero vector")
            row[4:7] = d / norm
        row[7:10] = np.asarray(light.color, dtype=np.float64) * float(light.intensity)
        row[10] = 1.0 if getattr(light, "shadows", False) else 0.0
    return table


def environment_color(environment) -> np.ndarray:
    """The environment radiance as 3 float32 (an ``Environment``, or a colour, or None = 0)."""
    color = getattr(environment, "color", environment)
    if color is None:
        color = (0.0, 0.0, 0.0)
    return np.asarray(color, dtype=np.float32).reshape(3)


class LightBuffers:
    """The packed light table on one context, uploaded once per context."""

    def __init__(self, table: np.ndarray):
        self.table = table
        self._buffers: dict[int, tuple[cl.Context, cl.Buffer, cl.Buffer]] = {}

    def get(self, context: cl.Context) -> tuple[cl.Buffer, cl.Buffer]:
        """(lights buffer, a 1-node dummy for the BVH arguments when nothing is traced)."""
        key = id(context)
        entry = self._buffers.get(key)
        if entry is None or entry[0] is not context:
            flags = cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR
            data = self.table if len(self.table) else np.zeros((1, LIGHT_FLOATS), np.float32)
            lights = cl.Buffer(context, flags, hostbuf=np.ascontiguousarray(data))
            dummy = cl.Buffer(context, cl.mem_flags.READ_ONLY, size=64)
            entry = self._buffers[key] = (context, lights, dummy)
        return entry[1], entry[2]


MAX_BAKED_LIGHTS = 16


def light_table_literal(table: np.ndarray) -> str:
    """The packed table as exact C hex-float literals, comma-separated (for -DLIGHT_TABLE).
    Made once a table: the lighting and SSR passes ask for their defines every frame."""
    return _table_literal(np.ascontiguousarray(table, np.float32).tobytes())


@functools.lru_cache(maxsize=32)
def _table_literal(raw: bytes) -> str:
    values = np.frombuffer(raw, np.float32)
    if not np.isfinite(values).all():
        raise ValueError("light parameters must be finite")
    return ",".join(float(v).hex() + "f" for v in values)


def shadow_defines(table: np.ndarray, features) -> dict:
    """N_LIGHTS, HAS_SHADOWS and, for up to MAX_BAKED_LIGHTS lights (unless
    ``features["bake_lights"]`` is False), LIGHT_TABLE: the lights compiled in as constants."""
    features = features or {}
    shadows = bool(len(table)) and bool(table[:, 10].any()) and bool(features.get("shadows", True))
    d = {"N_LIGHTS": len(table), "HAS_SHADOWS": int(shadows)}
    if shadows and features.get("alpha_mask", False):
        d["BVH_ALPHA"] = 1  # shadow rays pass through cut-out texels
    if 0 < len(table) <= MAX_BAKED_LIGHTS and features.get("bake_lights", True):
        d["LIGHT_TABLE"] = light_table_literal(table)
    return d


def scene_args(ctx: PassContext, has_shadows: bool, dummy: cl.Buffer) -> list:
    """The BVH node and triangle arguments: the scene's, or a dummy when no ray is traced."""
    if has_shadows:
        if ctx.scene is None:
            raise ValueError("shadow rays need ctx.scene (geometry.SceneBuffers)")
        return [ctx.scene.nodes, ctx.scene.tris]
    return [dummy, dummy]


def alpha_args(ctx: PassContext, alpha: bool, dummy: cl.Buffer, tri_material: bool) -> list:
    """The alpha-mask arguments (tri_uv, [tri_material,] mat_maps, texels, tex_info) of a ray
    tracing kernel: the scene's with -DBVH_ALPHA=1, else placeholders it does not read."""
    s = ctx.scene
    if alpha and s is not None:
        return [s.tri_uv, *([s.tri_material] if tri_material else []), s.mat_maps, s.texels, s.tex_info]
    return [dummy] * (5 if tri_material else 4)


def choose_lanes(features, device: cl.Device | None) -> int:
    """Pixels a work-item: 8 (explicit float8) on CPU devices, 1 elsewhere or without a device;
    ``features["shade_lanes"]`` overrides."""
    lanes = (features or {}).get("shade_lanes")
    if lanes is None:
        lanes = 8 if device is not None and bool(device.type & cl.device_type.CPU) else 1
    if int(lanes) not in (1, 8):
        raise ValueError(f"shade_lanes {lanes}: choose 1 or 8")
    return int(lanes)


def lane_grid(ctx: PassContext, lanes: int) -> PassContext:
    """The context to launch with: ``ceil(width / lanes)`` work-items a row."""
    return dataclasses.replace(ctx, width=math.ceil(ctx.width / lanes)) if lanes > 1 else ctx


class LightingPass:
    name = "lighting"
    kernel_file = "lighting"
    inputs = ports("depth", "normal", "position", "albedo", "orm")
    outputs = ports("direct", "reflect_weight")
    needs_geometry = True  # shadow rays (when a light casts them)

    def __init__(self, lights=(), environment=None, with_emission: bool = False, split: bool = False,
                 pack: bool = False):
        """``with_emission`` (scenes with emissive materials): also read the G-buffer's
        ``emission`` image and add it to ``direct`` (-DHAS_EMISSION=1), so that the beauty and
        the SSR reflections (which reuse the lit colour) show emissive surfaces.

        ``split`` (the SSR pass re-shades its hits): also write ``diffuse``, direct without the
        lights' specular reflection, and, when a light casts shadows, ``light_mask`` (bit k:
        light k is not shadowed; -DSHADE_SPLIT=1).

        ``pack``: also write the SSR inputs of ``ssr_cl.passes.pack`` (``packed_ports``) from
        the values the kernel holds, as ``PackPass`` would from memory (-DLIGHT_PACK=1); with
        ``split`` the packed colour is the diffuse part, which is then not written as an image."""
        self.with_emission = bool(with_emission)
        if self.with_emission:
            self.inputs = LightingPass.inputs + ports("emission")
        self.split = bool(split)
        self.pack = bool(pack)
        self.lights = tuple(lights)
        self.table = pack_lights(self.lights)
        self.env = environment_color(environment)
        self._buffers = LightBuffers(self.table)
        if self.split:
            casts = bool(len(self.table)) and bool(self.table[:, 10].any())
            diffuse = () if self.pack else ("diffuse",)
            self.outputs = LightingPass.outputs + ports(*diffuse, *(("light_mask",) if casts else ()))
        if self.pack:
            self.outputs = self.outputs + packed_ports(reshade=self.split)

    def set_lights(self, lights) -> None:
        """Replace the lights (a load ramp, a moving light): the table is repacked, so the
        defines change and each context's ``ProgramCache`` builds the new variant once. The
        ports stay as built: a ``split`` pass that writes no ``light_mask`` keeps writing none."""
        self.lights = tuple(lights)
        self.table = pack_lights(self.lights)
        self._buffers = LightBuffers(self.table)
        forget_defined_kernels(self)

    def defines(self, features, device: cl.Device | None = None) -> dict:
        d = shadow_defines(self.table, features)
        d["SHADE_LANES"] = choose_lanes(features, device)
        d["HAS_EMISSION"] = int(self.with_emission)
        if self.split:
            d["SHADE_SPLIT"] = 1
            d["SHADE_MASK"] = int(self.masked)
        if self.pack:
            d["LIGHT_PACK"] = 1
        return d

    @property
    def masked(self) -> bool:
        """Whether this pass writes ``light_mask`` (split, and a light cast shadows when built)."""
        return any(p.name == "light_mask" for p in self.outputs)

    def run(self, ctx: PassContext, images, wait_for=None) -> cl.Event:
        defines, kernel = defined_kernel(self, ctx, self.kernel_file)
        lights, dummy = self._buffers.get(ctx.context)
        args = [
            ctx.camera, lights, np.int32(len(self.table)),
            *(np.float32(c) for c in self.env),
            *scene_args(ctx, defines["HAS_SHADOWS"], dummy),
            *alpha_args(ctx, defines.get("BVH_ALPHA", False), dummy, tri_material=True),
            np.int32(ctx.width), np.int32(ctx.height),
            *(images[p.name] for p in self.inputs),
            images["direct"], images["reflect_weight"],
        ]
        masked = self.masked
        if self.split and not self.pack:
            args.append(images["diffuse"])
        if masked and defines["HAS_SHADOWS"]:
            args.append(images["light_mask"])
        if self.pack:
            args += [images[p.name] for p in packed_ports(reshade=self.split)]
        event = launch(kernel, lane_grid(ctx, defines["SHADE_LANES"]), args, wait_for)
        if masked and not defines["HAS_SHADOWS"]:  # shadows turned off for this render: all lit
            mask = images["light_mask"]
            return cl.enqueue_fill_buffer(ctx.queue, mask, np.uint32(0xFFFFFFFF), 0, mask.size,
                                          wait_for=[event])
        return event
