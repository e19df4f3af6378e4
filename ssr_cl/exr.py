"""Multi-channel EXR files of a rendered frame, tone-mapped previews and sequence names.

Writes the channel layout of docs/channels.md with OpenEXR's own Python binding (planar
channels, no conversion) and reads it, and writes PNG previews, through OpenImageIO. Every
file is written atomically: to ``.NAME.tmp-XXXXXXXX.SUFFIX`` in the destination's directory,
then renamed over the destination with ``os.replace``; on any failure the temporary file is
removed and an :class:`~ssr_cl.errors.SsrError` with a one-line message naming the path is
raised, so an existing output is never left half-written.

Channels
    ``channels`` are a dict ``name -> (H, W)`` array. :func:`channels_from_planes` builds it
    from the renderer's planar groups (``"beauty": (4, H, W)``, ``"depth": (H, W)``...),
    :func:`planes_from_channels` is its inverse. OpenEXR itself stores channels sorted by name;
    :func:`read_exr` returns them in :data:`CHANNEL_LAYOUT` order, unknown ones after, sorted.

Header
    ``header`` is a dict. ``worldToCamera`` and ``worldToNDC`` are the OpenEXR standard
    attributes (4x4, see "Matrices" below). Every other key is stored under the namespace
    ``ssrcl:`` (a key may already carry it), nested dicts flattened with ``:``:
    ``{"ssr": {"step_length": 0.1}}`` becomes ``ssrcl:ssr:step_length``, and a key
    ``"ssr:step_length"`` is the same attribute. Values:

    ============================  ==============================  ==========================
    value                         stored as                       read back as
    ============================  ==============================  ==========================
    ``str``                       string (an empty one is         ``str``
                                  not stored: EXR drops it)
    ``bool``                      int 0/1                         ``int``
    ``int`` in int32 range        int                             ``int``
    ``int`` beyond int32          decimal string                  ``str``
    ``float`` (numpy too)         float (32 bits: OpenEXR         ``float`` (float32
                                  through OIIO keeps no double)   precision)
    4x4 ``numpy.ndarray``         matrix (transposed, below)      4x4 float64 ndarray
    list / tuple / other ndarray  JSON text in a string           ``list`` (exact, doubles)
    ============================  ==============================  ==========================

    A string that is itself JSON of a list (starts with ``[``) reads back as that list.

Matrices
    Our matrices are column-vector, row-major: ``p_cam = M @ [x, y, z, 1]``. OpenEXR (like
    Imath) uses row vectors, ``p_cam = [x, y, z, 1] * M_exr``, so the file holds the transpose:
    ``M_exr = M.T``, whose last row is the translation. :func:`write_exr` transposes on the
    way out and :func:`read_exr` on the way in, so callers only ever see our convention.
    What the two camera matrices mean is OpenEXR's, not OpenGL's (docs/channels.md):
    ``worldToCamera`` maps into a left-handed camera space with +z the viewing direction (a
    point in front has z equal to its ``Z``), and ``worldToNDC`` maps, after the homogeneous
    divide, the image's upper-left corner to (0, 0) and its lower-right to (1, 1);
    ``camera.CameraMatrices.exr_world_to_camera`` / ``exr_world_to_ndc`` build them.
"""

from __future__ import annotations

import json
import os
import re
import secrets
from typing import Any, Mapping

import numpy as np
import OpenEXR
import OpenImageIO as oiio

from ssr_cl.errors import SsrError

#: The channels of the contract, in file order; the ``ref.*`` ones are optional (--reference).
CHANNEL_LAYOUT: tuple[str, ...] = (
    "R", "G", "B", "A",
    "Z",
    "N.X", "N.Y", "N.Z",
    "P.X", "P.Y", "P.Z",
    "albedo.R", "albedo.G", "albedo.B",
    "orm.R", "orm.G", "orm.B",
    "id",
    "direct.R", "direct.G", "direct.B",
    "emission.R", "emission.G", "emission.B",
    "ssr.R", "ssr.G", "ssr.B", "ssr.A",
    "ref.R", "ref.G", "ref.B", "ref.A",
)  # fmt: skip

#: Optional channels: only scenes that have them write them (``ref.*`` with --reference,
#: ``emission.*`` for emissive materials).
OPTIONAL_GROUPS: tuple[str, ...] = ("emission", "ref")

#: Channels that stay float32 when writing with ``half=True`` (depth needs range and +inf
#: where nothing was hit, positions range far from the origin; material indices must be exact).
FLOAT32_CHANNELS: frozenset[str] = frozenset({"Z", "P.X", "P.Y", "P.Z", "id"})

#: Planar groups of the renderer and the channels they map to, in order.
GROUPS: dict[str, tuple[str, ...]] = {
    "beauty": ("R", "G", "B", "A"),
    "depth": ("Z",),
    "normal": ("N.X", "N.Y", "N.Z"),
    "position": ("P.X", "P.Y", "P.Z"),
    "albedo": ("albedo.R", "albedo.G", "albedo.B"),
    "orm": ("orm.R", "orm.G", "orm.B"),
    "id": ("id",),
    "direct": ("direct.R", "direct.G", "direct.B"),
    "emission": ("emission.R", "emission.G", "emission.B"),
    "ssr": ("ssr.R", "ssr.G", "ssr.B", "ssr.A"),
    "ref": ("ref.R", "ref.G", "ref.B", "ref.A"),
}

#: ``--compression`` names -> OpenEXR's compressions
_COMPRESSIONS = {
    "none": OpenEXR.NO_COMPRESSION, "rle": OpenEXR.RLE_COMPRESSION, "zips": OpenEXR.ZIPS_COMPRESSION,
    "zip": OpenEXR.ZIP_COMPRESSION, "piz": OpenEXR.PIZ_COMPRESSION, "pxr24": OpenEXR.PXR24_COMPRESSION,
    "b44": OpenEXR.B44_COMPRESSION, "b44a": OpenEXR.B44A_COMPRESSION, "dwaa": OpenEXR.DWAA_COMPRESSION,
    "dwab": OpenEXR.DWAB_COMPRESSION,
}

NAMESPACE = "ssrcl"
CAMERA_MATRICES = ("worldToCamera", "worldToNDC")

_ORDER = {name: i for i, name in enumerate(CHANNEL_LAYOUT)}
_INT32 = (-(2**31), 2**31 - 1)


# --------------------------------------------------------------------------- channels


def channels_from_planes(planes: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Split planar groups into named ``(H, W)`` float32 channels (float16 groups stay float16:
    a ``--half`` read-back, written as they are).

    ``planes`` maps a group of :data:`GROUPS` to an array ``(C, H, W)``, or ``(H, W)`` for the
    one-channel groups ``depth`` and ``id``. C is the group's channel count; the four-channel
    groups (``beauty``, ``ssr``, ``ref``) also take C = 3 and then have no alpha channel.
    Example: ``{"beauty": rgba, "depth": z}`` -> ``{"R": .., "G": .., "B": .., "A": .., "Z": ..}``.
    Raises ``ValueError`` for an unknown group, a wrong channel count or mismatched sizes.
    """
    out: dict[str, np.ndarray] = {}
    shape: tuple[int, int] | None = None
    for group, array in planes.items():
        if group not in GROUPS:
            raise ValueError(f"unknown channel group {group!r} (known: {', '.join(GROUPS)})")
        names = GROUPS[group]
        a = np.asarray(array)
        if a.ndim == 2 and len(names) == 1:
            a = a[None]
        allowed = (len(names), 3) if len(names) == 4 else (len(names),)
        if a.ndim != 3 or a.shape[0] not in allowed:
            raise ValueError(
                f"channel group {group!r} wants shape ({'|'.join(map(str, allowed))}, H, W), "
                f"got {a.shape}"
            )
        if shape is None:
            shape = a.shape[1:]
        elif a.shape[1:] != shape:
            raise ValueError(f"channel group {group!r} is {a.shape[1:]}, others are {shape}")
        keep = a.dtype if a.dtype in (np.float16, np.float32) else np.float32  # half stays half
        for name, plane in zip(names, a):
            out[name] = np.ascontiguousarray(plane, dtype=keep)
    return out


def planes_from_channels(channels: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The inverse of :func:`channels_from_planes` for the groups whose channels are present.

    A group is returned when all its channels are there (four-channel groups also when only
    alpha is missing, then as ``(3, H, W)``); ``depth`` and ``id`` come back as ``(H, W)``.
    """
    out: dict[str, np.ndarray] = {}
    for group, names in GROUPS.items():
        if len(names) == 4 and names[3] not in channels:
            names = names[:3]
        if all(n in channels for n in names):
            stack = np.stack([np.asarray(channels[n], dtype=np.float32) for n in names])
            out[group] = stack[0] if len(names) == 1 else stack
    return out


def _ordered_names(names) -> list[str]:
    """Contract channels in :data:`CHANNEL_LAYOUT` order, then unknown ones sorted."""
    known = sorted((n for n in names if n in _ORDER), key=_ORDER.__getitem__)
    return known + sorted(n for n in names if n not in _ORDER)


# --------------------------------------------------------------------------- header


def _flatten(header: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in header.items():
        if not isinstance(key, str) or not key:
            raise ValueError(f"header key {key!r} is not a non-empty string")
        name = f"{prefix}:{key}" if prefix else key
        if isinstance(value, Mapping):
            flat.update(_flatten(value, name))
        else:
            flat[name] = value
    return flat


def _matrix44(name: str, value: Any) -> tuple[float, ...]:
    m = np.asarray(value, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"header {name!r} must be a 4x4 matrix, got shape {m.shape}")
    return tuple(float(v) for v in m.T.reshape(-1))  # row-vector (OpenEXR) convention


def _header_attributes(header: Mapping[str, Any] | None) -> list[tuple[str, Any, Any]]:
    """``(name, TypeDesc or None, value)`` for each attribute of ``header`` (see module doc)."""
    attrs: list[tuple[str, Any, Any]] = []
    for key, value in _flatten(header or {}).items():
        if key in CAMERA_MATRICES:
            attrs.append((key, oiio.TypeMatrix44, _matrix44(key, value)))
            continue
        name = key if key.startswith(NAMESPACE + ":") else f"{NAMESPACE}:{key}"
        if isinstance(value, np.ndarray) and value.shape == (4, 4):
            attrs.append((name, oiio.TypeMatrix44, _matrix44(name, value)))
        elif isinstance(value, (np.ndarray, list, tuple)):
            data = value.tolist() if isinstance(value, np.ndarray) else list(value)
            try:
                text = json.dumps(data, allow_nan=True)
            except TypeError as e:
                raise ValueError(f"header {name!r}: a list of unsupported values ({e})") from e
            attrs.append((name, oiio.TypeString, text))
        elif isinstance(value, str):
            if value:
                attrs.append((name, oiio.TypeString, value))
        elif isinstance(value, (bool, np.bool_)):
            attrs.append((name, oiio.TypeInt, int(bool(value))))
        elif isinstance(value, (int, np.integer)):
            v = int(value)
            if _INT32[0] <= v <= _INT32[1]:
                attrs.append((name, oiio.TypeInt, v))
            else:
                attrs.append((name, oiio.TypeString, str(v)))
        elif isinstance(value, (float, np.floating)):
            attrs.append((name, oiio.TypeFloat, float(value)))
        else:
            raise ValueError(f"header {name!r}: unsupported value type {type(value).__name__}")
    return attrs


def _set_nested(tree: dict[str, Any], path: list[str], value: Any) -> None:
    for part in path[:-1]:
        node = tree.get(part)
        if not isinstance(node, dict):
            node = tree[part] = {}
        tree = node
    tree[path[-1]] = value


def _header_from_spec(spec) -> dict[str, Any]:
    header: dict[str, Any] = {}
    for attr in spec.extra_attribs:
        name, value, t = attr.name, attr.value, attr.type
        is_matrix = t.basetype == oiio.FLOAT and t.aggregate == oiio.MATRIX44
        if name in CAMERA_MATRICES:
            if is_matrix:
                header[name] = np.asarray(value, dtype=np.float64).reshape(4, 4).T.copy()
            continue
        if not name.startswith(NAMESPACE + ":"):
            continue
        if is_matrix:
            value = np.asarray(value, dtype=np.float64).reshape(4, 4).T.copy()
        elif isinstance(value, str) and value.startswith("["):
            try:
                value = json.loads(value)
            except ValueError:
                pass
        elif isinstance(value, tuple):
            value = list(value)
        _set_nested(header, name.split(":")[1:], value)
    return header


# --------------------------------------------------------------------------- atomic writes


def _one_line(text: str) -> str:
    return " ".join(str(text).split()) or "unknown error"


# the name _temp_path gives: .NAME.tmp-XXXXXXXX.SUFFIX (8 hex digits)
_TEMP_NAME = re.compile(r"^\.(?P<target>.+)\.tmp-[0-9a-f]{8}\.[A-Za-z]+$")


def temporary_target(name: str) -> str | None:
    """The file name that the temporary file ``name`` was going to become, or None when
    ``name`` is not one of this module's temporaries (``.m.0003.exr.tmp-1a2b3c4d.exr`` ->
    ``m.0003.exr``)."""
    match = _TEMP_NAME.match(name)
    return match["target"] if match else None


def _temp_path(path: str, suffix: str) -> str:
    """Create an empty, new temporary file beside ``path`` and return its name.

    Created with ``O_EXCL`` and mode 0o666 (less the umask), so the renamed output gets the
    permissions an ordinary new file would have.
    """
    directory, base = os.path.split(os.path.abspath(path))
    for _ in range(16):
        tmp = os.path.join(directory, f".{base}.tmp-{secrets.token_hex(4)}{suffix}")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"no free temporary name in {directory}")


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path``, then rename it over ``path``."""
    path = os.fspath(path)
    tmp = None
    try:
        tmp = _temp_path(path, ".tmp")
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
        tmp = None
    except OSError as e:
        raise SsrError(f"cannot write {path}: {_one_line(e.strerror or e)}") from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def _oiio_error(out=None) -> str:
    msg = out.geterror() if out is not None else ""
    return _one_line(msg or oiio.geterror() or "OpenImageIO reported no detail")


def _atomic_write(path, suffix: str, spec, pixels: np.ndarray, what: str) -> None:
    """Write ``pixels`` with ``spec`` to a temporary ``suffix`` file, then rename it to path."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise SsrError(f"cannot write {what} {path}: it is a directory")
    tmp = None
    out = None
    try:
        tmp = _temp_path(path, suffix)
        out = oiio.ImageOutput.create(tmp)
        if out is None:
            raise SsrError(f"cannot write {what} {path}: {_oiio_error()}")
        if not out.open(tmp, spec):
            raise SsrError(f"cannot write {what} {path}: {_oiio_error(out)}")
        if not out.write_image(pixels):
            raise SsrError(f"cannot write {what} {path}: {_oiio_error(out)}")
        ok = out.close()
        out = None
        if not ok:
            raise SsrError(f"cannot write {what} {path}: {_oiio_error()}")
        os.replace(tmp, path)
        tmp = None
    except SsrError:
        raise
    except OSError as e:
        raise SsrError(f"cannot write {what} {path}: {_one_line(e.strerror or e)}") from e
    except Exception as e:  # anything else (an OpenImageIO exception, a bad argument)
        raise SsrError(f"cannot write {what} {path}: {_one_line(e)}") from e
    finally:  # also on KeyboardInterrupt: close what is open, remove what is half-written
        if out is not None:
            try:
                out.close()
            except Exception:
                pass
        if tmp is not None:
            try:
                os.remove(tmp)
            except OSError:
                pass


# --------------------------------------------------------------------------- EXR


def write_exr(
    path,
    channels: Mapping[str, np.ndarray],
    header: Mapping[str, Any] | None = None,
    half: bool = False,
    compression: str = "zip",
    threads: int = 0,
) -> None:
    """Write ``channels`` (``name -> (H, W)`` array) and ``header`` to the EXR file ``path``.

    Channels are written in :data:`CHANNEL_LAYOUT` order, unknown names appended after,
    sorted; any name is allowed. Pixels are float32, ``compression``-compressed (an OpenEXR
    name: ``zip``, ``piz``, ``dwaa``, ``none``...), scanline, written by OpenEXR's own Python
    binding from the planar arrays (OpenImageIO's writer interleaves them into one buffer
    and, with mixed half/float channels, converts each channel pixel by pixel: 2-3x slower,
    docs/results.md "Output path"); ``threads`` > 0 sets OpenEXR's thread pool (process-wide)
    to that many threads, 0 leaves it. With ``half=True`` every channel
    is stored as half float **except** ``Z``, ``P.*`` and ``id`` (:data:`FLOAT32_CHANNELS`),
    which stay float32; half keeps ~3 significant digits
    (relative error <= 2**-11) and overflows to inf above 65504. ``header`` is described in the
    module docstring (camera matrices in our column-vector convention, the rest under
    ``ssrcl:``). Atomic: the file appears complete or not at all.

    Raises ``ValueError`` for malformed channels or header values (a programming error) and
    :class:`SsrError` with a one-line message naming ``path`` when the file cannot be written.
    """
    if not channels:
        raise ValueError("write_exr needs at least one channel")
    names = _ordered_names(channels)
    planes = [np.asarray(channels[n]) for n in names]
    shape = planes[0].shape
    for name, plane in zip(names, planes):
        if plane.ndim != 2 or plane.shape != shape or 0 in plane.shape:
            raise ValueError(f"channel {name!r} is {plane.shape}, expected (H, W) = {shape}")
    if compression not in _COMPRESSIONS:
        raise ValueError(f"unknown EXR compression {compression!r} (known: {', '.join(_COMPRESSIONS)})")
    attrs = _header_attributes(header)  # validate before touching the disk

    # planar channels as they are (float32 views, no interleaving copy); half channels from
    # float16 arrays, so that no per-channel format conversion runs in the library
    pixels = {}
    for name, plane in zip(names, planes):
        dtype = np.float16 if half and name not in FLOAT32_CHANNELS else np.float32
        pixels[name] = np.ascontiguousarray(plane, dtype=dtype)
    exr_header = {"compression": _COMPRESSIONS[compression], "type": OpenEXR.scanlineimage}
    for name, typedesc, value in attrs:
        if typedesc == oiio.TypeMatrix44:
            exr_header[name] = np.asarray(value, dtype=np.float32).reshape(4, 4)
        elif typedesc == oiio.TypeInt:
            exr_header[name] = int(value)
        elif typedesc == oiio.TypeFloat:
            exr_header[name] = float(value)
        elif typedesc == oiio.TypeString:
            exr_header[name] = str(value)
        else:  # a type _header_attributes learnt later: say so rather than write it wrong
            raise ValueError(f"header {name!r}: no OpenEXR attribute for {typedesc}")
    _atomic_write_exr(path, exr_header, pixels, threads)


def _openexr_write(tmp: str, header: dict, pixels: dict, threads: int) -> None:
    """OpenEXR's own writer: one scanline part of planar numpy channels (their dtypes are the
    file's pixel types). ``threads`` > 0 sets OpenEXR's (process-wide) thread pool."""
    if threads and OpenEXR.global_thread_count() != threads:
        OpenEXR.set_global_thread_count(int(threads))
    with OpenEXR.File(header, pixels) as f:
        f.write(tmp)


def _atomic_write_exr(path, header: dict, pixels: dict, threads: int) -> None:
    path = os.fspath(path)
    if os.path.isdir(path):
        raise SsrError(f"cannot write EXR {path}: it is a directory")
    tmp = None
    try:
        tmp = _temp_path(path, ".exr")
        _openexr_write(tmp, header, pixels, threads)
        os.replace(tmp, path)
        tmp = None
    except OSError as e:
        raise SsrError(f"cannot write EXR {path}: {_one_line(e.strerror or e)}") from e
    except Exception as e:  # an OpenEXR error (a full disk, a bad attribute)
        raise SsrError(f"cannot write EXR {path}: {_one_line(e)}") from e
    finally:  # also on KeyboardInterrupt: remove what is half-written
        if tmp is not None:
            try:
                os.remove(tmp)
            except OSError:
                pass


def read_exr(path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read an EXR file: ``(channels, header)``.

    ``channels`` maps each channel name to an ``(H, W)`` float32 array (half channels are
    widened), in :data:`CHANNEL_LAYOUT` order then unknown names sorted. ``header`` holds
    ``worldToCamera``/``worldToNDC`` (4x4 float64, our column-vector convention) when present
    and the ``ssrcl:`` attributes, unflattened into nested dicts without the namespace (see
    the module docstring); other attributes (compression, dates...) are left out.
    Raises :class:`SsrError` naming ``path`` when it is missing, unreadable or corrupt.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise SsrError(f"cannot read EXR {path}: no such file")
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise SsrError(f"cannot read EXR {path}: {_oiio_error()}")
    try:
        spec = inp.spec()
        pixels = inp.read_image(0, 0, 0, spec.nchannels, oiio.TypeFloat)
        if pixels is None or inp.has_error:
            raise SsrError(f"cannot read EXR {path}: {_oiio_error(inp)}")
        header = _header_from_spec(spec)
        names = list(spec.channelnames)
    except SsrError:
        raise
    except Exception as e:
        raise SsrError(f"cannot read EXR {path}: {_one_line(e)}") from e
    finally:
        inp.close()
    pixels = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, -1)
    index = {n: i for i, n in enumerate(names)}
    channels = {n: np.ascontiguousarray(pixels[..., index[n]]) for n in _ordered_names(names)}
    return channels, header


# --------------------------------------------------------------------------- previews


def _aces_fitted(x: np.ndarray) -> np.ndarray:
    """Narkowicz's fit of the ACES filmic curve, no exposure scale; maps [0, inf) to [0, 1]."""
    return np.clip((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0)


def _srgb_oetf(v: np.ndarray) -> np.ndarray:
    """Linear [0, 1] to sRGB-encoded [0, 1] (IEC 61966-2-1)."""
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1.0 / 2.4) - 0.055)


def tonemap(rgb: np.ndarray) -> np.ndarray:
    """Linear radiance, planar ``(3, H, W)`` or interleaved ``(H, W, 3)``, to sRGB uint8 (H, W, 3).

    ACES-fitted curve (Narkowicz 2015) with no exposure, then the sRGB OETF, rounded. Never
    fails on bad values: NaN and negative values (and -inf) become 0, +inf becomes white.
    A ``(3, H, 3)`` array is taken as planar (the project's convention).
    """
    a = np.asarray(rgb)
    if a.ndim != 3 or 3 not in (a.shape[0], a.shape[-1]):
        raise ValueError(f"tonemap wants (3, H, W) or (H, W, 3), got {a.shape}")
    if a.shape[0] == 3:
        a = np.moveaxis(a, 0, -1)
    x = np.nan_to_num(a.astype(np.float64), nan=0.0, posinf=1e6, neginf=0.0)
    x = np.clip(x, 0.0, 1e6)  # the curve is 1 (clipped) long before 1e6; avoids x*x overflow
    v = _srgb_oetf(_aces_fitted(x))
    return np.ascontiguousarray(np.clip(np.rint(v * 255.0), 0, 255).astype(np.uint8))


def write_png(path, rgb_uint8: np.ndarray) -> None:
    """Write an 8-bit ``(H, W, C)`` image (C = 1, 3 or 4; ``(H, W)`` for grey) as PNG, atomically.

    The pixels are written as they are (already sRGB-encoded). Raises ``ValueError`` for a
    wrong shape or dtype and :class:`SsrError` naming ``path`` when it cannot be written.
    """
    a = np.asarray(rgb_uint8)
    if a.ndim == 2:
        a = a[..., None]
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] not in (1, 3, 4) or 0 in a.shape:
        raise ValueError(f"write_png wants uint8 (H, W, 1|3|4), got {a.dtype} {a.shape}")
    spec = oiio.ImageSpec(a.shape[1], a.shape[0], a.shape[2], oiio.TypeUInt8)
    spec.attribute("oiio:ColorSpace", "sRGB")
    _atomic_write(path, ".png", spec, np.ascontiguousarray(a), "PNG")


def write_preview(path, linear_rgb: np.ndarray) -> None:
    """Tone-map linear RGB (``(3, H, W)`` or ``(H, W, 3)``) with :func:`tonemap`, write a PNG."""
    write_png(path, tonemap(linear_rgb))


# --------------------------------------------------------------------------- sequences


def frame_name_pattern(pattern_path, n_frames: int) -> re.Pattern:
    """A regular expression matching the file names (no folder) of every frame that
    :func:`frame_path` gives for this pattern and length."""
    root, ext = os.path.splitext(os.path.basename(os.fspath(pattern_path)))
    digits = max(4, len(str(n_frames - 1)))
    return re.compile(rf"^{re.escape(root)}\.[0-9]{{{digits}}}{re.escape(ext)}$")


def frame_path(pattern_path, frame: int, n_frames: int):
    """The file name of ``frame`` (0-based) of an ``n_frames`` sequence.

    The frame number goes before the extension, zero-padded to 4 digits or more when
    ``n_frames - 1`` needs more: ``out.exr`` -> ``out.0007.exr``, ``a/b.v2.exr`` ->
    ``a/b.v2.0007.exr``, ``out`` -> ``out.0007``. Always numbered, even for one frame.
    Returns a ``str``, or a path object of the same type as ``pattern_path``.
    """
    if n_frames < 1 or not 0 <= frame < n_frames:
        raise ValueError(f"frame {frame} is outside a sequence of {n_frames} frames")
    text = os.fspath(pattern_path)
    root, ext = os.path.splitext(text)
    digits = max(4, len(str(n_frames - 1)))
    name = f"{root}.{frame:0{digits}d}{ext}"
    return name if isinstance(pattern_path, str) else type(pattern_path)(name)
