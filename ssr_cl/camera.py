"""Camera matrices and the packed camera struct the kernels read.

Conventions (docs/channels.md "Camera and pixels"):
- view space is right-handed, the camera at the origin looking down -Z, +Y up;
  ``depth = -z_view`` (distance along the viewing axis);
- clip space is OpenGL's: ``ndc = clip.xyz / clip.w`` in [-1, 1], ``clip.w = -z_view``;
- pixel (x, y) has its centre at (x + 0.5, y + 0.5), row 0 is the top (NDC y = +1).

Matrices are row-major 4x4 and act on column vectors: ``p_view = world_to_view @ p_world``.

The EXR header carries the camera in OpenEXR's own conventions instead (docs/channels.md):
``exr_world_to_camera`` (camera space left-handed, +z the viewing direction, so camera z equals
the ``Z`` channel of a point in front) and ``exr_world_to_ndc`` (after the divide (0, 0) is the
upper-left corner of the image and (1, 1) the lower-right, z in [0, 1] from near to far).
They are given here in the same column-vector form; ``exr.write_exr`` transposes them to the
file's row-vector layout.
``CAMERA_DTYPE`` mirrors ``struct Camera`` in ``kernels/common.h`` field for field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

CAMERA_DTYPE = np.dtype(
    [
        ("world_to_view", np.float32, 16),
        ("view_to_world", np.float32, 16),
        ("view_to_clip", np.float32, 16),
        ("clip_to_view", np.float32, 16),
        ("position", np.float32, 4),
        ("width", np.float32),
        ("height", np.float32),
        ("near_plane", np.float32),
        ("far_plane", np.float32),
        ("tan_half_fov_y", np.float32),
        ("aspect", np.float32),
        ("pad0", np.float32),
        ("pad1", np.float32),
    ]
)


_FLIP_Z = np.diag([1.0, 1.0, -1.0, 1.0])
# OpenGL clip (x, y, z, w) -> ((x + w) / 2, (w - y) / 2, (z + w) / 2, w): after the divide,
# x in [-1, 1] -> [0, 1] left to right, y in [1, -1] (top to bottom) -> [0, 1], z -> [0, 1].
_CLIP_TO_EXR_NDC = np.array([
    [0.5, 0.0, 0.0, 0.5],
    [0.0, -0.5, 0.0, 0.5],
    [0.0, 0.0, 0.5, 0.5],
    [0.0, 0.0, 0.0, 1.0],
])


# 3-vectors as tuples of floats: a moving camera builds its matrices every frame, and numpy's
# call overhead on 3 elements (cross, norm, matmul) was ~0.13 ms of host time a frame
def vec3(v) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


def dot3(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross3(a, b) -> tuple[float, float, float]:
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]


def norm3(a) -> float:
    return math.sqrt(dot3(a, a))


def unit3(a) -> tuple[float, float, float]:
    n = norm3(a)
    if not n > 0.0:  # zero or NaN: no direction (a camera's checks come first; this is the guard)
        raise ValueError(f"the vector {tuple(a)} has no direction")
    return a[0] / n, a[1] / n, a[2] / n


def look_at(position, target, up) -> np.ndarray:
    """World-to-view matrix of a camera at ``position`` looking at ``target``."""
    eye = vec3(position)
    forward = unit3(tuple(t - e for t, e in zip(vec3(target), eye)))
    right = unit3(cross3(forward, vec3(up)))
    true_up = cross3(right, forward)
    back = (-forward[0], -forward[1], -forward[2])
    return np.array([[*right, -dot3(right, eye)], [*true_up, -dot3(true_up, eye)], [*back, -dot3(back, eye)],
                     [0.0, 0.0, 0.0, 1.0]])


def perspective(fov_y_degrees: float, aspect: float, near: float, far: float) -> np.ndarray:
    """OpenGL perspective projection: view space to clip space."""
    f = 1.0 / np.tan(np.radians(fov_y_degrees) / 2.0)
    m = np.zeros((4, 4))
    m[0, 0] = f / aspect
    m[1, 1] = f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


@dataclass(frozen=True)
class CameraMatrices:
    """The matrices of one camera at one image size, in float64 for the host."""

    world_to_view: np.ndarray
    view_to_clip: np.ndarray
    position: np.ndarray
    width: int
    height: int
    near: float
    far: float
    fov_y: float

    @classmethod
    def from_camera(cls, camera, width: int | None = None, height: int | None = None):
        """Build from a ``scene.Camera`` (any object with its fields); sizes override it."""
        w = int(width if width is not None else camera.width)
        h = int(height if height is not None else camera.height)
        return cls(
            world_to_view=look_at(camera.position, camera.look_at, camera.up),
            view_to_clip=perspective(camera.fov_y, w / h, camera.near, camera.far),
            position=np.asarray(camera.position, dtype=np.float64),
            width=w,
            height=h,
            near=float(camera.near),
            far=float(camera.far),
            fov_y=float(camera.fov_y),
        )

    @property
    def world_to_clip(self) -> np.ndarray:
        return self.view_to_clip @ self.world_to_view

    @property
    def exr_world_to_camera(self) -> np.ndarray:
        """OpenEXR ``worldToCamera`` (column-vector form): our view space with z negated, so
        +x right, +y up, +z the viewing direction (left-handed), z == depth in front."""
        return _FLIP_Z @ self.world_to_view

    @property
    def exr_world_to_ndc(self) -> np.ndarray:
        """OpenEXR ``worldToNDC`` (column-vector form): after the divide by w (= depth), x and y
        are (pixel + 0.5) / size with (0, 0) the image's upper-left corner and (1, 1) its
        lower-right; z is OpenGL's depth remapped to [0, 1] (near 0, far 1)."""
        return _CLIP_TO_EXR_NDC @ self.world_to_clip

    @property
    def tan_half_fov_y(self) -> float:
        return float(np.tan(np.radians(self.fov_y) / 2.0))

    def primary_directions(self) -> np.ndarray:
        """World-space primary ray directions, shape (H, W, 3), scaled so that the ray
        parameter t equals view-axis depth (the view-space direction has z = -1)."""
        ys, xs = np.mgrid[0 : self.height, 0 : self.width]
        ndc_x = 2.0 * (xs + 0.5) / self.width - 1.0
        ndc_y = 1.0 - 2.0 * (ys + 0.5) / self.height
        t = self.tan_half_fov_y
        d_view = np.stack(
            [ndc_x * t * self.width / self.height, ndc_y * t, -np.ones_like(ndc_x)], axis=-1
        )
        return d_view @ self.world_to_view[:3, :3]  # rows of R are the view axes: R^T d

    def pack(self) -> np.ndarray:
        """The ``struct Camera`` the kernels read, as a one-element CAMERA_DTYPE array."""
        c = np.zeros(1, dtype=CAMERA_DTYPE)
        # both inverses in one call: numpy's per-call cost is most of a 4 x 4 inverse
        view_to_world, clip_to_view = np.linalg.inv(np.stack([self.world_to_view, self.view_to_clip]))
        c["world_to_view"] = self.world_to_view.ravel()
        c["view_to_world"] = view_to_world.ravel()
        c["view_to_clip"] = self.view_to_clip.ravel()
        c["clip_to_view"] = clip_to_view.ravel()
        c["position"][0, :3] = self.position
        c["width"], c["height"] = self.width, self.height
        c["near_plane"], c["far_plane"] = self.near, self.far
        c["tan_half_fov_y"] = self.tan_half_fov_y
        c["aspect"] = self.width / self.height
        return c


# A default lag-1 sequence renders a frame at lag 0 where the view moved more than this from the
# previous frame (``view_shift``): there, the previous frame's reflection would sit visibly out of
# place. mirror_floor's orbit at 640x360 on the split CPU (bench.lag, docs/results.md): 30 frames,
# shift ~0.02, lag-1 RMSE 0.016 against single; 10 frames, ~0.05-0.066, 0.028; no reflection at
# all, 0.040. The README says so; ``--lag 1`` pipelines every frame regardless.
CUT_SHIFT = 0.05


def view_shift(a, b) -> float:
    """How far the view moves on screen from camera ``a`` to camera ``b`` (``scene.Camera``s of
    one image size), as a fraction of the image's diagonal: the largest displacement, in b's
    image, of the points that a's image centre and four corners show at a's focus distance
    (``|look_at - position|``, the depth the view is framed for). A turn, a move and a zoom all
    count; a point behind b (or on its eye plane) counts as infinitely far. 0 for equal cameras."""
    ma, mb = CameraMatrices.from_camera(a), CameraMatrices.from_camera(b)
    focus = norm3(tuple(t - p for t, p in zip(vec3(a.look_at), vec3(a.position))))
    tan_y = ma.tan_half_fov_y
    # the points in a's view space, then in the world: look_at's rotation is orthonormal, so
    # its inverse is its transpose (rows of R are the view axes: R^T d is d @ R); no solve
    view = _SHIFT_NDC * np.array([tan_y * ma.width / ma.height * focus, tan_y * focus, focus])
    world = view @ ma.world_to_view[:3, :3] + ma.position
    to_clip = mb.world_to_clip
    clip = world @ to_clip[:, :3].T + to_clip[:, 3]  # (5, 4)
    if not np.all(clip[:, 3] > 1e-9 * focus):
        return math.inf
    moved = (clip[:, :2] / clip[:, 3:] - _SHIFT_NDC[:, :2]) * (0.5 * mb.width, 0.5 * mb.height)
    return float(np.sqrt(np.max(np.einsum("ij,ij->i", moved, moved))) / math.hypot(mb.width, mb.height))


# the image centre and four corners (NDC x, y) and the view-space z of the points view_shift
# follows, at unit focus distance
_SHIFT_NDC = np.array([[0.0, 0.0, -1.0], [-1.0, -1.0, -1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0],
                       [1.0, 1.0, -1.0]])


def is_cut(previous, camera) -> bool:
    """Whether a default-lag sequence renders ``camera``'s frame at lag 0: there is a previous
    frame and the view moved more than ``CUT_SHIFT`` from it (``view_shift``)."""
    return previous is not None and view_shift(previous, camera) > CUT_SHIFT
