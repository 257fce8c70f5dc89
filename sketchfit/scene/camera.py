"""Cameras and projection, following COLMAP's conventions and using COLMAP's own camera code.

Frames
------
- world: the scene's frame (the point cloud's units, usually metres).
- camera: x right, y down, z forward (looking direction); ``x_cam = R @ x_world + t``
  (COLMAP's ``cam_from_world``).
- pixel: x to the right, y down, the top-left corner of the image is (0, 0), so
  the centre of the first pixel is (0.5, 0.5) (COLMAP).

Every perspective camera model COLMAP defines is supported, fisheye ones included
(:data:`CAMERA_MODELS`).  Their projection and unprojection are pycolmap's own
(``pycolmap.Camera.img_from_cam`` / ``cam_from_img``, vectorised in C++): a second
implementation in numpy was 1.5-4x slower and could only ever agree with it.
Projection applies the lens distortion, because strokes are drawn on the photos
as they are on disk.  ``VSFM_RADIAL`` (VisualSFM's measurement distortion, used for
NVM scenes) is not a COLMAP model and is computed here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

# COLMAP's perspective camera models: name -> (COLMAP's model id, parameter names in COLMAP's
# order, fisheye).  The first one or two parameters are focal lengths, the next two the principal
# point; the rest are distortion coefficients.  EQUIRECTANGULAR (id 17, a spherical panorama
# with no focal length) is left out: every part of sketchfit needs a focal length.
_COLMAP_MODELS: dict[str, tuple[int, tuple[str, ...], bool]] = {
    "SIMPLE_PINHOLE": (0, ("f", "cx", "cy"), False),
    "PINHOLE": (1, ("fx", "fy", "cx", "cy"), False),
    "SIMPLE_RADIAL": (2, ("f", "cx", "cy", "k"), False),
    "RADIAL": (3, ("f", "cx", "cy", "k1", "k2"), False),
    "OPENCV": (4, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"), False),
    "OPENCV_FISHEYE": (5, ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"), True),
    "FULL_OPENCV": (6, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"), False),
    "FOV": (7, ("fx", "fy", "cx", "cy", "omega"), False),
    "SIMPLE_RADIAL_FISHEYE": (8, ("f", "cx", "cy", "k"), True),
    "RADIAL_FISHEYE": (9, ("f", "cx", "cy", "k1", "k2"), True),
    "THIN_PRISM_FISHEYE": (10, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "sx1", "sy1"), True),
    "RAD_TAN_THIN_PRISM_FISHEYE": (
        11,
        ("fx", "fy", "cx", "cy", "k0", "k1", "k2", "k3", "k4", "k5", "p0", "p1", "s0", "s1", "s2", "s3"),
        True,
    ),
    "SIMPLE_DIVISION": (12, ("f", "cx", "cy", "k"), False),
    "DIVISION": (13, ("fx", "fy", "cx", "cy", "k"), False),
    "SIMPLE_FISHEYE": (14, ("f", "cx", "cy"), True),
    "FISHEYE": (15, ("fx", "fy", "cx", "cy"), True),
    "EUCM": (16, ("fx", "fy", "cx", "cy", "alpha", "beta"), False),
}

#: Parameter names per model, in COLMAP's order.
CAMERA_MODELS: dict[str, tuple[str, ...]] = {name: p for name, (_, p, _) in _COLMAP_MODELS.items()}
# VisualSFM's single radial term acts on the *measured* (distorted) normalised coordinates:
# x_undistorted = x_distorted * (1 + r * |x_distorted|^2) (PBA's "measurement distortion").
# Not a COLMAP model; used for NVM scenes.
CAMERA_MODELS["VSFM_RADIAL"] = ("f", "cx", "cy", "r")

#: COLMAP's numeric model ids (the binary format's).
MODEL_IDS: dict[str, int] = {name: mid for name, (mid, _, _) in _COLMAP_MODELS.items()}

#: The fisheye models: their projection is not a pinhole's even with every coefficient zero.
FISHEYE_MODELS = frozenset(name for name, (_, _, fisheye) in _COLMAP_MODELS.items() if fisheye)

#: Number of focal lengths of each model (1: f, 2: fx, fy).
N_FOCAL: dict[str, int] = {name: 1 if p[0] == "f" else 2 for name, p in CAMERA_MODELS.items()}

#: Leading parameters of each model that are linear in pixels (focal lengths, principal point);
#: the rest are distortion coefficients.
N_LINEAR: dict[str, int] = {name: n + 2 for name, n in N_FOCAL.items()}

#: A pixel's ray is kept when projecting it back lands within this of the pixel (COLMAP's own
#: undistortion converges far below it).  Beyond a fisheye's 90 degrees, or where a strong
#: distortion polynomial folds back, pycolmap returns a ray that does not project back: NaN here.
RAY_TOLERANCE_PX = 1e-4

_PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")


@dataclass
class Camera:
    """Intrinsics of one camera.

    Attributes
    ----------
    model : str
        One of :data:`CAMERA_MODELS`.
    width, height : int
        Image size in pixels.
    params : (p,) float
        The model's parameters in COLMAP's order.
    """

    model: str
    width: int
    height: int
    params: np.ndarray
    # pycolmap's camera for these intrinsics, rebuilt when they change (see _colmap_camera).
    _pc: Any = field(default=None, init=False, repr=False, compare=False)
    _pc_key: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        self.params = np.asarray(self.params, dtype=np.float64).reshape(-1)
        if self.model not in CAMERA_MODELS:
            raise ValueError(f"camera model {self.model!r} is not supported (supported: {', '.join(CAMERA_MODELS)})")
        if self.params.size != len(CAMERA_MODELS[self.model]):
            raise ValueError(
                f"camera model {self.model} takes {len(CAMERA_MODELS[self.model])} "
                f"parameters ({', '.join(CAMERA_MODELS[self.model])}), got {self.params.size}"
            )

    def __getstate__(self):
        # pycolmap objects are rebuilt on demand, not pickled (worker processes, deep copies).
        state = dict(self.__dict__)
        state["_pc"] = state["_pc_key"] = None
        return state

    # -- intrinsics -----------------------------------------------------------------------
    @property
    def focal(self) -> tuple[float, float]:
        p = self.params
        if N_FOCAL[self.model] == 1:
            return float(p[0]), float(p[0])
        return float(p[0]), float(p[1])

    @property
    def principal_point(self) -> tuple[float, float]:
        n = N_FOCAL[self.model]
        return float(self.params[n]), float(self.params[n + 1])

    @property
    def K(self) -> np.ndarray:
        """(3, 3) pinhole calibration matrix (distortion not included)."""
        fx, fy = self.focal
        cx, cy = self.principal_point
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def is_fisheye(self) -> bool:
        return self.model in FISHEYE_MODELS

    @property
    def has_distortion(self) -> bool:
        """False when the projection is a pinhole's (no model distortion, or all its coefficients zero)."""
        if self.model in _PINHOLE_MODELS:
            return False
        return self.is_fisheye or bool(np.any(self._dist_params() != 0))

    def _dist_params(self) -> np.ndarray:
        return self.params[N_LINEAR[self.model] :]

    def scaled(self, factor: float) -> Camera:
        """The same camera for an image resized by ``factor`` (COLMAP's rescale)."""
        p = self.params.copy()
        p[: N_LINEAR[self.model]] *= factor
        return Camera(self.model, int(round(self.width * factor)), int(round(self.height * factor)), p)

    def _colmap_camera(self):
        """pycolmap's camera for the current intrinsics (cached; rebuilt if they were changed in place)."""
        key = (self.model, self.width, self.height, self.params.tobytes())
        if self._pc_key != key:
            import pycolmap

            self._pc = pycolmap.Camera(
                model=self.model, width=int(self.width), height=int(self.height), params=self.params.tolist()
            )
            self._pc_key = key
        return self._pc

    # -- distortion in normalised coordinates ---------------------------------------------
    def distort(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply the lens distortion to normalised coordinates (x/z, y/z) of points in front.

        The result, scaled by the focal lengths and offset by the principal point, is the
        pixel (for a fisheye model: its distorted angle-proportional coordinates).
        """
        if self.model in _PINHOLE_MODELS:
            return u, v
        if self.model == "VSFM_RADIAL":
            return self._vsfm_distort(u, v)
        u = np.asarray(u, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        pts = np.empty((u.size, 3))
        pts[:, 0] = u.ravel()
        pts[:, 1] = v.ravel()
        pts[:, 2] = 1.0
        px = self._colmap_camera().img_from_cam(pts)
        fx, fy = self.focal
        cx, cy = self.principal_point
        return ((px[:, 0] - cx) / fx).reshape(u.shape), ((px[:, 1] - cy) / fy).reshape(v.shape)

    def undistort(self, ud: np.ndarray, vd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Invert :meth:`distort` (NaN where no ray in front of the camera gives that point)."""
        if not self.has_distortion:
            return ud, vd
        if self.model == "VSFM_RADIAL":
            s = 1 + self.params[3] * (ud * ud + vd * vd)
            return ud * s, vd * s
        ud = np.asarray(ud, dtype=np.float64)
        fx, fy = self.focal
        cx, cy = self.principal_point
        px = np.column_stack([fx * ud.ravel() + cx, fy * np.asarray(vd, dtype=np.float64).ravel() + cy])
        r = self.cam_from_img(px)
        return r[:, 0].reshape(ud.shape), r[:, 1].reshape(ud.shape)

    def _vsfm_distort(self, u, v):
        # Solve rd * (1 + r rd^2) = ru for the distorted radius rd (Newton, from rd = ru).
        r = self.params[3]
        ru = np.sqrt(u * u + v * v)
        rd = ru.copy()
        for _ in range(8):
            rd = rd - (rd * (1 + r * rd * rd) - ru) / (1 + 3 * r * rd * rd)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(ru > 0, rd / np.where(ru > 0, ru, 1.0), 1.0)
        return u * s, v * s

    # -- projection -----------------------------------------------------------------------
    def img_from_cam(self, points_cam: np.ndarray) -> np.ndarray:
        """Project camera-frame points to pixels (with distortion).

        Parameters
        ----------
        points_cam : (n, 3) float
            Points in the camera frame.

        Returns
        -------
        (n, 2) float pixel coordinates; NaN for points not in front of the camera (z below
        machine epsilon: COLMAP's cheirality test).
        """
        pc = np.ascontiguousarray(points_cam, dtype=np.float64).reshape(-1, 3)
        if self.model != "VSFM_RADIAL":
            return self._colmap_camera().img_from_cam(pc)
        z = pc[:, 2]
        front = z >= np.finfo(np.float64).eps
        zs = np.where(front, z, 1.0)
        u, v = self._vsfm_distort(pc[:, 0] / zs, pc[:, 1] / zs)
        fx, fy = self.focal
        cx, cy = self.principal_point
        out = np.stack([fx * u + cx, fy * v + cy], axis=1)
        out[~front] = np.nan
        return out

    def cam_from_img(self, pixels: np.ndarray) -> np.ndarray:
        """Rays (normalised coordinates, z = 1) through pixel coordinates.

        Returns
        -------
        (n, 3) float, the camera-frame direction [x/z, y/z, 1] of each pixel; NaN rows for
        pixels no ray in front of the camera projects to (a fisheye's pixels beyond 90
        degrees from the axis, the outside of a distortion that folds back): checked by
        projecting each ray back (:data:`RAY_TOLERANCE_PX`).
        """
        px = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion:
            fx, fy = self.focal
            cx, cy = self.principal_point
            return np.column_stack([(px[:, 0] - cx) / fx, (px[:, 1] - cy) / fy, np.ones(len(px))])
        if self.model == "VSFM_RADIAL":
            fx, fy = self.focal
            cx, cy = self.principal_point
            u, v = self.undistort((px[:, 0] - cx) / fx, (px[:, 1] - cy) / fy)
            return np.column_stack([u, v, np.ones(len(px))])
        pc = self._colmap_camera()
        rays = np.ones((len(px), 3))
        rays[:, :2] = pc.cam_from_img(px)
        back = pc.img_from_cam(rays)
        with np.errstate(invalid="ignore"):
            bad = ~(np.abs(back - px).max(axis=1) <= RAY_TOLERANCE_PX)
        rays[bad] = np.nan
        return rays


def quat_to_rotation(qvec: np.ndarray) -> np.ndarray:
    """(3, 3) rotation from a unit quaternion [qw, qx, qy, qz] (COLMAP order)."""
    w, x, y, z = np.asarray(qvec, dtype=np.float64) / np.linalg.norm(qvec)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion [qw, qx, qy, qz] with qw >= 0 from a (3, 3) rotation."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    quat = np.asarray(q)
    quat /= np.linalg.norm(quat)
    return quat if quat[0] >= 0 else -quat


@dataclass
class Projection:
    """Points projected into one view.

    Attributes
    ----------
    pixels : (n, 2) float
        Pixel coordinates (COLMAP convention); undefined (NaN or not) where ``in_front`` is False.
    depth : (n,) float
        Camera-frame z (distance along the optical axis), scene units.
    in_front : (n,) bool
        z > a small positive epsilon.
    in_image : (n,) bool
        In front and inside [0, width) x [0, height).
    """

    pixels: np.ndarray
    depth: np.ndarray
    in_front: np.ndarray
    in_image: np.ndarray


@dataclass
class View:
    """One calibrated photo: a camera and its pose.

    Attributes
    ----------
    name : str
        The image's name as the model names it (relative to ``images/``).
    camera : Camera
    R : (3, 3) float
        Rotation cam_from_world.
    t : (3,) float
        Translation cam_from_world: ``x_cam = R @ x + t``.
    image_id, camera_id : int
        Ids in the source model (kept for writing it back).
    """

    name: str
    camera: Camera
    R: np.ndarray
    t: np.ndarray
    image_id: int = 0
    camera_id: int = 0
    extra: dict = field(default_factory=dict)
    # pycolmap's rigid transform for the current pose, rebuilt when it changes (see _colmap_pose).
    _pose: Any = field(default=None, init=False, repr=False, compare=False)
    _pose_key: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_pose"] = state["_pose_key"] = None
        return state

    def _colmap_pose(self):
        """pycolmap's ``Rigid3d`` for the current pose (3x faster than a numpy (n, 3) @ (3, 3))."""
        key = (self.R.tobytes(), self.t.tobytes())
        if self._pose_key != key:
            import pycolmap

            self._pose = pycolmap.Rigid3d(pycolmap.Rotation3d(self.R), self.t)
            self._pose_key = key
        return self._pose

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in the world frame, -R^T t."""
        return -self.R.T @ self.t

    @property
    def viewing_direction(self) -> np.ndarray:
        """(3,) unit optical axis (camera +z) in the world frame."""
        return self.R[2].copy()

    @property
    def P(self) -> np.ndarray:
        """(3, 4) pinhole camera matrix K [R | t] (the paper's P_i; no distortion)."""
        return self.camera.K @ np.hstack([self.R, self.t[:, None]])

    def cam_from_world(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) world points to the camera frame, float64 (float32 clouds too: 1e-6 px needs it)."""
        a = np.asarray(points)
        out = np.asarray(self._colmap_pose() * np.ascontiguousarray(a, dtype=np.float64).reshape(-1, 3))
        return out.reshape(3) if a.ndim == 1 else out

    def project(self, points: np.ndarray, min_depth: float = 1e-9) -> Projection:
        """Project world points into this view, with the lens distortion.

        Parameters
        ----------
        points : (n, 3) float
            World coordinates.
        min_depth : float
            Points with camera z at or below this are "behind" the camera.
        """
        pc = self.cam_from_world(points)
        depth = pc[:, 2]
        in_front = depth > min_depth
        pixels = self.camera.img_from_cam(pc)
        x, y = pixels[:, 0], pixels[:, 1]
        with np.errstate(invalid="ignore"):  # NaN behind the camera
            in_image = in_front & (x >= 0) & (x < self.camera.width) & (y >= 0) & (y < self.camera.height)
        return Projection(pixels, depth, in_front, in_image)

    def rays(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World-frame rays through pixels: (origin (3,), unit directions (n, 3)).

        NaN directions for pixels no ray in front of the camera reaches (see
        :meth:`Camera.cam_from_img`).
        """
        d_cam = self.camera.cam_from_img(pixels)
        d = d_cam @ self.R  # R^T applied to row vectors
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return self.center, d


# ---------------------------------------------------------------------------------------
# Validation of untrusted intrinsics and poses (every scene reader calls these).

#: Largest image side accepted, in pixels.  The largest photos made today (medium-format
#: backs, stitched panoramas aside) are about 15000 px wide; sketchfit allocates per-view
#: buffers of width x height (depth buffers, masks), so a corrupt width of 2e9 would ask
#: for exabytes long after the scene was opened.
MAX_IMAGE_SIDE = 100_000

#: A quaternion shorter than this is not a rotation (a zero quaternion, or a corrupt one):
#: COLMAP would silently turn it into the identity or into NaNs.
MIN_QUATERNION_NORM = 1e-6

#: Tolerance of the orthonormality check of a rotation matrix read from a model.
ROTATION_TOLERANCE = 1e-6


def intrinsics_problem(model: str, width, height, params) -> str | None:
    """What is wrong with a camera's intrinsics, or None when they are usable.

    Checks: width and height are integers in 1..:data:`MAX_IMAGE_SIDE`, every
    parameter is finite (focal lengths, principal point, distortion), the focal
    lengths are positive, and (for a known model) the number of parameters.
    """
    try:
        w_ok = int(width) == width
        h_ok = int(height) == height
    except (TypeError, ValueError, OverflowError):
        w_ok = h_ok = False
    if not (w_ok and h_ok and 0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE):
        return (
            f"image size {width}x{height} is out of range: width and height must be integers in "
            f"1..{MAX_IMAGE_SIDE} pixels (no camera makes larger photos, and sketchfit allocates "
            f"width x height buffers per view)"
        )
    p = np.asarray(params, dtype=np.float64).reshape(-1)
    names = CAMERA_MODELS.get(model)
    if names is not None and p.size != len(names):
        return f"{model} takes {len(names)} parameters ({', '.join(names)}), got {p.size}"
    names = names or tuple(f"params[{i}]" for i in range(p.size))
    for name, val in zip(names, p):
        if not np.isfinite(val):
            return f"camera parameter {name} is {float(val)}: every parameter must be a finite number"
    if model in CAMERA_MODELS:
        n_focal = N_FOCAL[model]
        for name, val in zip(names[:n_focal], p[:n_focal]):
            if not val > 0:
                return f"focal length {name} = {float(val)!r} must be positive"
    return None


def quaternion_problem(q) -> str | None:
    """What is wrong with a raw quaternion [qw, qx, qy, qz] read from a file, or None."""
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    if q.size != 4 or not np.all(np.isfinite(q)):
        return f"the rotation quaternion {q.tolist()} is not 4 finite numbers"
    m = float(np.abs(q).max())
    n = m * float(np.linalg.norm(q / m)) if m > 0 else 0.0  # scaled: no overflow for 1e200
    if not (np.isfinite(n) and n >= MIN_QUATERNION_NORM):
        return f"the rotation quaternion {q.tolist()} has length {n:.3g}: not a rotation"
    return None


def pose_problem(R, t) -> str | None:
    """What is wrong with a pose (rotation matrix R, translation t) after reading, or None."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if t.size != 3 or not np.all(np.isfinite(t)):
        return f"the translation {t.tolist()} is not 3 finite numbers"
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        return "the rotation is not finite (NaN or infinite quaternion)"
    err = float(np.abs(R @ R.T - np.eye(3)).max())
    if err > ROTATION_TOLERANCE or np.linalg.det(R) <= 0:
        return f"the rotation is not a rotation matrix (|R R^T - I| = {err:.3g}, det {np.linalg.det(R):.3g})"
    return None


#: A 3x3 rotation written as 9 numbers in a text file (NVM_V3_R9T, Bundler) this close to a
#: rotation is snapped to the nearest one (writers print 6 to 10 digits); farther is corrupt.
ROTATION_SNAP_TOLERANCE = 1e-3


def rotation_from_matrix(m) -> tuple[np.ndarray | None, str | None]:
    """The rotation nearest a 3x3 matrix read from a file (row by row), or (None, what is wrong)."""
    R = np.asarray(m, dtype=np.float64).reshape(3, 3)
    if not np.all(np.isfinite(R)):
        return None, "the rotation matrix is not 9 finite numbers"
    u, _, vt = np.linalg.svd(R)
    Rn = u @ vt
    err = float(np.abs(R - Rn).max())
    if np.linalg.det(Rn) < 0 or err > ROTATION_SNAP_TOLERANCE:
        return None, (
            f"the 3x3 matrix is not a rotation (|R - nearest rotation| = {err:.3g}, det {np.linalg.det(R):.3g})"
        )
    return Rn, None


def check_camera(camera: Camera, path, field: str | None) -> None:
    """Raise an InputError naming ``path`` and ``field`` when the camera's intrinsics are unusable."""
    msg = intrinsics_problem(camera.model, camera.width, camera.height, camera.params)
    if msg is not None:
        from sketchfit.errors import InputError

        raise InputError(path, msg, field)
