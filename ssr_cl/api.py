"""The Python API: ``ssr_cl.load_scene``, ``ssr_cl.devices`` and ``ssr_cl.render``.

    import ssr_cl
    scene = ssr_cl.load_scene("scenes/mirror_floor.toml", **{"materials.floor.roughness": 0.1})
    frame = ssr_cl.render(scene, width=320, height=180, mode="single", reference=True)
    frame["RGBA"].shape      # (180, 320, 4): the EXR's R G B A
    frame["N"], frame["Z"]   # (H, W, 3) N.X N.Y N.Z, (H, W, 1) Z: groups named as in the EXR
    frame["ssr.A"]           # (H, W): one channel by its EXR name
    frame.header["time_ms"]  # the EXR header's values (ssrcl: namespace dropped)
    frame.write_exr("out.exr"); png = frame.preview()  # (H, W, 3) uint8, tone-mapped

The same code path as ``ssr-cl render`` (``frames.frame_channels`` / ``frame_header``), so the
arrays are what the EXR would hold (docs/channels.md). Errors are ``ssr_cl.errors.SsrError``s
with the command line's one-line messages; scene warnings (no lights) are ``warnings``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ssr_cl.errors import UsageError

#: EXR channel groups in file order: the name a group has in a RenderedFrame -> its channels'
#: prefix in the EXR ("" for R G B A, which carry no prefix).
_PREFIX = {"RGBA": "", "Z": "Z", "N": "N", "P": "P", "albedo": "albedo", "orm": "orm", "id": "id",
           "direct": "direct", "ssr": "ssr", "ref": "ref"}


def load_scene(path, **overrides):
    """A scene file (TOML, or a bare .glb/.gltf/.obj/.ply mesh) with dotted-key overrides as
    ``--set`` takes them (docs/scenes.md "Overrides"): ``load_scene(p, camera__fov_y=40)`` or
    ``load_scene(p, **{"materials.floor.roughness": 0.1})`` (``__`` stands for a dot)."""
    from ssr_cl.scene import load_scene as _load

    return _load(path, {k.replace("__", "."): v for k, v in overrides.items()})


def devices(cpu_split: bool = False):
    """Every OpenCL device (``ssr_cl.devices.DeviceInfo``: ``index`` "P:D" as the selection
    flags take it, name, type, platform and its version...), as ``ssr-cl devices`` lists them.
    ``cpu_split``: as ``--cpu-split``, before anything has touched OpenCL in this process.
    ``ssr_cl.devices(...)`` is this (the module is callable)."""
    from ssr_cl import devices as _devices

    return _devices(cpu_split=cpu_split)


def _group_channels(name: str, channels: Mapping[str, np.ndarray]) -> list[str]:
    prefix = _PREFIX[name]
    if prefix in ("", "Z", "id"):
        want = ("R", "G", "B", "A") if prefix == "" else (prefix,)
        return [c for c in want if c in channels]
    return [c for c in channels if c.startswith(prefix + ".")]


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """One rendered frame: ``channels`` by EXR name (``"N.X"``: (H, W) float32), the header
    values (``header``) and what made it (``settings``, ``roles``). ``frame[name]`` is a group
    as (H, W, C) (``"RGBA"``, ``"Z"``, ``"N"``, ``"P"``, ``"albedo"``, ``"orm"``, ``"id"``,
    ``"direct"``, ``"ssr"``, ``"ref"``) or one channel as (H, W) (``"ssr.A"``)."""

    channels: dict[str, np.ndarray]
    header: dict[str, Any]
    settings: Any = field(repr=False)
    roles: Any = field(repr=False, default=None)

    @property
    def groups(self) -> dict[str, np.ndarray]:
        """Every group present, name -> (H, W, C) float32."""
        return {g: self[g] for g in _PREFIX if _group_channels(g, self.channels)}

    @property
    def shape(self) -> tuple[int, int]:
        return self.channels["R"].shape

    def __getitem__(self, name: str) -> np.ndarray:
        if name in _PREFIX:
            names = _group_channels(name, self.channels)
            if not names:
                raise KeyError(f"{name!r}: not in this frame (ref needs reference=True)")
            return np.stack([self.channels[c] for c in names], axis=-1)
        if name in self.channels:
            return self.channels[name]
        raise KeyError(f"{name!r}: not a channel or group; groups: {', '.join(self.groups)}")

    def __contains__(self, name: str) -> bool:
        return name in self.channels or (name in _PREFIX and bool(_group_channels(name, self.channels)))

    def write_exr(self, path, half: bool | None = None) -> Path:
        """Write the frame as ``ssr-cl render`` would (atomic, its folder made); ``half``
        defaults to the settings'. Returns the path."""
        from ssr_cl.exr import write_exr

        from ssr_cl.errors import SsrError

        use_half = self.settings.half if half is None else half
        try:
            Path(path).parent.mkdir(parents=True, exist_ok=True)  # as the command line does
        except OSError as error:
            raise SsrError(f"cannot create the folder of {path}: {error.strerror}") from None
        header = {k: v for k, v in self.header.items()}
        write_exr(path, self.channels, header, half=use_half)
        return Path(path)

    def preview(self) -> np.ndarray:
        """The beauty tone-mapped as ``--preview`` writes it: (H, W, 3) uint8 sRGB."""
        from ssr_cl.exr import tonemap

        return tonemap(self["RGBA"][..., :3])


def _ssr_params(ssr):
    from ssr_cl.ssr_params import SsrParams

    if ssr is None:
        return SsrParams()
    if isinstance(ssr, SsrParams):
        return ssr
    if isinstance(ssr, Mapping):
        try:
            return SsrParams(**ssr)
        except TypeError as e:
            raise UsageError(f"ssr: {e}") from None
    raise UsageError(f"ssr: give an SsrParams or a dict of its fields, not {type(ssr).__name__}")


def render(scene, width: int | None = None, height: int | None = None, mode: str = "single",
           ssr=None, reference: bool = False, ssr_method: str | None = None,
           reference_spp: int = 1,
           main_device: str | None = None, ssr_device: str | None = None, lag: int | None = None,
           frame: int = 0, frames: int = 1, half: bool = False) -> RenderedFrame:
    """Render one frame of ``scene`` (a ``Scene`` or a path for :func:`load_scene`).

    ``mode``: ``"single"``, ``"hybrid"`` or ``"auto"`` as ``--mode``; ``ssr``: an ``SsrParams``
    or a dict of its fields (``{"step_length": 0.05}``); ``reference``: add the ray-traced
    ``ref`` group (``reference_spp`` > 1: glossy pixels average that many GGX-sampled rays);
    ``ssr_method``: one of ``ssr_cl.ssr_methods.METHODS`` (None: the default, as the command
    line's); ``main_device`` / ``ssr_device``: SPECs as the flags take them. With
    ``frames > 1`` the sequence along ``[[camera.path]]`` is rendered in order and frame
    number ``frame`` is returned (a lag-1 hybrid frame needs its predecessors).
    """
    from ssr_cl import devices as _devices
    from ssr_cl.frames import frame_channels, frame_header
    from ssr_cl.scene import Scene, scene_warnings
    from ssr_cl.schedules import make_renderer
    from ssr_cl.settings import RenderSettings

    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    if not (isinstance(frames, int) and frames >= 1 and isinstance(frame, int) and 0 <= frame < frames):
        raise UsageError(f"frame {frame!r} of frames {frames!r}: need 0 <= frame < frames")
    from ssr_cl.ssr_methods import DEFAULT_METHOD

    settings = RenderSettings(mode=mode, ssr_method=ssr_method or DEFAULT_METHOD, ssr=_ssr_params(ssr),
                              reference=reference or reference_spp > 1, reference_spp=reference_spp,
                              lag=lag, half=half)
    scene = scene.with_size(width, height)
    for message in scene_warnings(scene):
        warnings.warn(message, stacklevel=2)
    found = _devices.list_devices()
    roles = _devices.choose_roles(found, main_device, ssr_device)
    renderer = make_renderer(scene, settings, roles)
    got = None
    for index, result in renderer.frames(frames):
        if index == frame:
            got = result
            break
    if got is None:  # frames() yields every index in order: a bug if not
        raise RuntimeError(f"the renderer yielded no frame {frame} of {frames}")
    return RenderedFrame(frame_channels(got), frame_header(got, settings, roles), settings, roles)
