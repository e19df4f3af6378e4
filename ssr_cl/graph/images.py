"""The image table: every image of the frame declared once (name, type, size rule, producer).

A ``Port`` is a named planar image (or a per-segment list, or a small record) that a pass reads
or writes. Passes take their ports from :data:`IMAGES` instead of declaring them again, and
``compile_graph`` checks that what a consumer declares matches what its producer declares.

Three fields say how an image crosses between devices (``ssr_cl.graph.plan.Copy``):

- ``crossing``: the part a copy carries when the frame's compacted region is known (a field of
  :class:`ssr_cl.graph.region.Region`: ``"rows"``, ``"reach_rows"`` or ``"segments"``); None:
  all of it;
- ``fill``: what the destination holds outside that part (filled before the copy), or None;
- ``record``: a small record that the host reads right after its producer (the region the
  compaction found), so that it sizes launches and copies; it never crosses as an image.

No OpenCL here: the graph, ``memory`` and the tests use it without a device.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Port:
    """A named planar image a pass reads or writes."""

    name: str
    channels: int
    dtype: Any = np.float32
    description: str = ""
    per_segment: bool = False  # a list with one entry per 8-pixel row segment, not an image
    elements: int | None = None  # a small fixed-size record, not an image
    producer: str = ""  # the pass that writes it (the image table's word; "" for ad-hoc ports)
    crossing: str | None = None  # the Region field a copy carries, None: the whole image
    fill: Any = None  # the destination's value outside the copied part
    record: bool = False  # read to the host after its producer; never copied as an image
    pyramid: bool = False  # ``channels`` values a cell of every level of a 2x2 pyramid (hiz_levels)
    pyramid_from: int = 0  # the first level stored (``pyramid_levels``): the levels below are read elsewhere

    def shape(self, width: int, height: int) -> tuple[int, ...]:
        if self.elements is not None:
            return (self.elements,)
        if self.per_segment:
            return (self.channels * height * (-(-width // 8)),)
        if self.pyramid:
            cells = sum(w * h for w, h, _ in pyramid_levels(width, height, self.pyramid_from))
            return (self.channels * max(cells, 1),)  # a 1 x 1 image's colour pyramid is empty: one cell
        return (height, width) if self.channels == 1 else (self.channels, height, width)

    def nbytes(self, width: int, height: int) -> int:
        # math.prod, not np.prod: the same integer, without numpy's ~20 us a call (copies
        # and launches ask this every frame)
        return math.prod(self.shape(width, height)) * np.dtype(self.dtype).itemsize

    def empty(self, width: int, height: int) -> np.ndarray:
        return np.empty(self.shape(width, height), dtype=self.dtype)

    @property
    def layout(self) -> tuple:
        """What producer and consumer must agree on: channels, element type, size rule."""
        return (self.channels, np.dtype(self.dtype).str, self.per_segment, self.elements, self.pyramid,
                self.pyramid_from)

    def describe_layout(self) -> str:
        size = (f"{self.elements} elements" if self.elements is not None
                else "per segment" if self.per_segment
                else "per pyramid cell" if self.pyramid else "per pixel")
        return f"{self.channels} x {np.dtype(self.dtype).name} {size}"


HIZ_MAX_LEVELS = 14  # kernels/ssr.cl's HIZ_MAX_LEVELS: 1 x 1 top cells up to 8192 pixels


def hiz_levels(width: int, height: int) -> tuple[tuple[int, int, int], ...]:
    """(cells across, cells down, offset in cells) of each level of the min-max depth pyramid
    (kernels/hiz.cl): level 0 a cell a pixel, each next level ceil(half) of the one below, up
    to the first 1 x 1 level, at most ``HIZ_MAX_LEVELS`` levels."""
    levels, w, h, off = [], max(int(width), 1), max(int(height), 1), 0
    while True:
        levels.append((w, h, off))
        if (w == 1 and h == 1) or len(levels) == HIZ_MAX_LEVELS:
            return tuple(levels)
        off += w * h
        w, h = -(-w // 2), -(-h // 2)


def pyramid_levels(width: int, height: int, first: int = 0) -> tuple[tuple[int, int, int], ...]:
    """``hiz_levels`` from level ``first`` on, offsets counted from that level's start: the
    layout of a pyramid that does not store its lowest levels (the colour pyramid reads its
    level 0 from ``ssr_color`` itself). Empty when the pyramid has no level ``first``."""
    levels = hiz_levels(width, height)[first:]
    base = levels[0][2] if levels else 0
    return tuple((w, h, off - base) for w, h, off in levels)


def _table(*ports: Port) -> dict[str, Port]:
    table: dict[str, Port] = {}
    for p in ports:
        assert p.name not in table, p.name
        table[p.name] = p
    return table


f32, f16, i32, u32 = np.float32, np.float16, np.int32, np.uint32

IMAGES: dict[str, Port] = _table(
    # G-buffer (primary rays through the BVH)
    Port("depth", 1, f32, "view-axis depth in metres, +inf on a miss", producer="gbuffer"),
    Port("normal", 3, f32, "world-space unit normal as the mesh orients it", producer="gbuffer"),
    Port("position", 3, f32, "world-space position", producer="gbuffer"),
    Port("albedo", 3, f32, "base colour", producer="gbuffer"),
    Port("orm", 3, f32, "occlusion, roughness, metalness", producer="gbuffer"),
    Port("material", 1, i32, "material index, -1 on a miss", producer="gbuffer"),
    Port("prim", 1, i32, "original triangle index, -1 on a miss", producer="gbuffer"),
    Port("emission", 3, f32, "emitted radiance (emissiveFactor x emissiveTexture); scenes with "
         "emissive materials only", producer="gbuffer"),
    # lighting
    Port("direct", 3, f32, "direct + ambient radiance; environment on the background", producer="lighting"),
    Port("reflect_weight", 4, f16, "what the merge multiplies the reflection by: F_schlick(f0, |n.v|) x "
         "occlusion (rgb), and the roughness clamped to [0, 1] (a), -1 on the background", producer="lighting"),
    Port("diffuse", 3, f32, "direct without the lights' specular reflection: the view-independent part "
         "(SSR re-shading)", producer="lighting"),
    Port("light_mask", 1, u32, "bit k set when light k < 32 is not shadowed (SSR re-shading, scenes "
         "with shadows)", producer="lighting", crossing="reach_rows"),  # read at hit pixels
    # pack: the SSR inputs, the only data that crosses to the SSR device
    Port("ssr_depth", 1, f32, "view-axis depth, +inf on a miss", producer="pack", crossing="reach_rows"),
    Port("ssr_normal", 2, f16, "octahedral world normal in [-1, 1]^2", producer="pack",
         crossing="reach_rows"),  # the hit test reads the hit pixel's normal
    Port("ssr_material", 2, f16, "roughness, metalness", producer="pack",
         crossing="reach_rows"),  # re-shading reads the hit pixel's roughness
    Port("ssr_color", 3, f16, "lit colour (its diffuse part when SSR re-shades), clamped to the half range",
         producer="pack", crossing="reach_rows"),
    Port("ssr_f0", 3, f16, "Fresnel f0 = mix(0.04, albedo, metalness) (SSR re-shading)", producer="pack",
         crossing="reach_rows"),
    # compact: which 8-pixel segments reflect, and the rows that matter
    Port("ssr_segments", 1, i32, "indices of the reflective 8-pixel row segments", per_segment=True,
         producer="compact", crossing="segments"),
    Port("ssr_region", 1, i32, "count, reflective rows, reachable rows (8 ints)", elements=8,
         producer="compact", record=True),
    # hiz: the min-max depth pyramid of the hiz method, built on the SSR device
    Port("ssr_hiz", 2, f32, "min-max depth pyramid: (lowest, highest) depth a cell, level 0 the "
         "depth range of each pixel's tangent plane", producer="hiz", pyramid=True),
    Port("ssr_color_mips", 3, f32, "colour pyramid from level 1: the mean of 2x2 cells below (level 0 "
         "is ssr_color itself; cone-traced glossy reflections)", producer="mips", pyramid=True, pyramid_from=1),
    # SSR (and its debug outputs); outside the reflective rows nothing was marched
    Port("ssr", 4, f16, "reflected radiance rgb, confidence in [0, 1]", producer="ssr", crossing="rows",
         fill=np.uint16(0)),
    Port("ssr_status", 1, i32, "0 skipped, 1 hit, 2 offscreen, 3 max distance, 4 step cap, 5 back-face, "
         "6 rejected", producer="ssr", crossing="rows", fill=np.int32(0)),
    Port("ssr_hit_px", 2, f32, "continuous pixel coordinates of the hit, -1 if none", producer="ssr",
         crossing="rows", fill=np.float32(-1.0)),
    Port("ssr_steps", 1, i32, "steps taken", producer="ssr", crossing="rows", fill=np.int32(0)),
    # merge and the ray-traced reference
    Port("beauty", 4, f32, "final RGB, A = 1 on geometry", producer="merge"),
    Port("ref", 4, f32, "ray-traced reflection rgb, A = 1 where visible on screen", producer="reference"),
)


def ports(*names: str) -> tuple[Port, ...]:
    """The table's ports of ``names``, in that order (a pass's ``inputs`` or ``outputs``)."""
    return tuple(IMAGES[n] for n in names)
