"""Cameras and vectorised projection, following COLMAP's conventions.

Frames
------
- world: the scene's frame (the point cloud's units, usually metres).
- camera: x right, y down, z forward (looking direction); ``x_cam = R @ x_world + t``
  (COLMAP's ``cam_from_world``).
- pixel: x to the right, y down, the top-left corner of the image is (0, 0), so
  the centre of the first pixel is (0.5, 0.5) (COLMAP).

Projection applies the camera model's lens distortion, because strokes are
drawn on the photos as they are on disk.  It agrees with pycolmap's
``Camera.img_from_cam`` to well below 1e-6 px (tested).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Parameter names per model, in COLMAP's order.
CAMERA_MODELS: dict[str, tuple[str, ...]] = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
    "FULL_OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
    # VisualSFM's single radial term acts on the *measured* (distorted) normalised
    # coordinates: x_undistorted = x_distorted * (1 + r * |x_distorted|^2) (PBA's
    # "measurement distortion").  Not a COLMAP model; used for NVM scenes.
    "VSFM_RADIAL": ("f", "cx", "cy", "r"),
}

#: Leading parameters of each model that are linear in pixels (focal lengths, principal point);
#: the rest are distortion coefficients.
N_LINEAR = {
    "SIMPLE_PINHOLE": 3,
    "PINHOLE": 4,
    "SIMPLE_RADIAL": 3,
    "RADIAL": 3,
    "OPENCV": 4,
    "FULL_OPENCV": 4,
    "VSFM_RADIAL": 3,
}

# COLMAP's numeric model ids (used by the binary format).
MODEL_IDS = {"SIMPLE_PINHOLE": 0, "PINHOLE": 1, "SIMPLE_RADIAL": 2, "RADIAL": 3, "OPENCV": 4, "FULL_OPENCV": 6}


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

    def __post_init__(self):
        self.params = np.asarray(self.params, dtype=np.float64).reshape(-1)
        if self.model not in CAMERA_MODELS:
            raise ValueError(f"camera model {self.model!r} is not supported (supported: {', '.join(CAMERA_MODELS)})")
        if self.params.size != len(CAMERA_MODELS[self.model]):
            raise ValueError(
                f"camera model {self.model} takes {len(CAMERA_MODELS[self.model])} "
                f"parameters ({', '.join(CAMERA_MODELS[self.model])}), got {self.params.size}"
            )

    # -- intrinsics -----------------------------------------------------------------------
    @property
    def focal(self) -> tuple[float, float]:
        p = self.params
        if self.model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "VSFM_RADIAL"):
            return float(p[0]), float(p[0])
        return float(p[0]), float(p[1])

    @property
    def principal_point(self) -> tuple[float, float]:
        p = self.params
        if self.model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "VSFM_RADIAL"):
            return float(p[1]), float(p[2])
        return float(p[2]), float(p[3])

    @property
    def K(self) -> np.ndarray:
        """(3, 3) pinhole calibration matrix (distortion not included)."""
        fx, fy = self.focal
        cx, cy = self.principal_point
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return self.model not in ("SIMPLE_PINHOLE", "PINHOLE") and bool(np.any(self._dist_params() != 0))

    def _dist_params(self) -> np.ndarray:
        n = N_LINEAR[self.model]
        return self.params[n:]

    def scaled(self, factor: float) -> Camera:
        """The same camera for an image resized by ``factor`` (COLMAP's rescale)."""
        p = self.params.copy()
        n_lin = N_LINEAR[self.model]
        p[:n_lin] *= factor
        return Camera(self.model, int(round(self.width * factor)), int(round(self.height * factor)), p)

    # -- distortion in normalised coordinates ---------------------------------------------
    def distort(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply the lens distortion to normalised coordinates (x/z, y/z)."""
        m, d = self.model, self._dist_params()
        if m in ("SIMPLE_PINHOLE", "PINHOLE"):
            return u, v
        if m == "VSFM_RADIAL":
            # Solve rd * (1 + r rd^2) = ru for the distorted radius rd (Newton, from rd = ru).
            r = d[0]
            ru = np.sqrt(u * u + v * v)
            rd = ru.copy()
            for _ in range(8):
                rd = rd - (rd * (1 + r * rd * rd) - ru) / (1 + 3 * r * rd * rd)
            with np.errstate(invalid="ignore", divide="ignore"):
                s = np.where(ru > 0, rd / np.where(ru > 0, ru, 1.0), 1.0)
            return u * s, v * s
        uu, vv, uv = u * u, v * v, u * v
        r2 = uu + vv
        if m == "SIMPLE_RADIAL":
            radial = d[0] * r2
            return u + u * radial, v + v * radial
        if m == "RADIAL":
            radial = d[0] * r2 + d[1] * r2 * r2
            return u + u * radial, v + v * radial
        k1, k2, p1, p2 = d[:4]
        if m == "OPENCV":
            radial = k1 * r2 + k2 * r2 * r2
        else:  # FULL_OPENCV
            k3, k4, k5, k6 = d[4:8]
            r4, r6 = r2 * r2, r2 * r2 * r2
            radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6) - 1
        du = u * radial + 2 * p1 * uv + p2 * (r2 + 2 * uu)
        dv = v * radial + 2 * p2 * uv + p1 * (r2 + 2 * vv)
        return u + du, v + dv

    def undistort(self, ud: np.ndarray, vd: np.ndarray, iterations: int = 20) -> tuple[np.ndarray, np.ndarray]:
        """Invert :meth:`distort` by fixed-point iteration (as COLMAP does)."""
        if not self.has_distortion:
            return ud, vd
        if self.model == "VSFM_RADIAL":
            s = 1 + self.params[3] * (ud * ud + vd * vd)
            return ud * s, vd * s
        u, v = ud.copy(), vd.copy()
        for _ in range(iterations):
            du, dv = self.distort(u, v)
            u, v = u - (du - ud), v - (dv - vd)
        return u, v

    # -- projection -----------------------------------------------------------------------
    def img_from_cam(self, points_cam: np.ndarray) -> np.ndarray:
        """Project camera-frame points to pixels (with distortion).

        Parameters
        ----------
        points_cam : (n, 3) float
            Points in the camera frame; z must be non-zero (callers mask z <= 0).

        Returns
        -------
        (n, 2) float pixel coordinates.
        """
        pc = np.asarray(points_cam, dtype=np.float64)
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = pc[:, 0] / z, pc[:, 1] / z
        u, v = self.distort(u, v)
        fx, fy = self.focal
        cx, cy = self.principal_point
        return np.stack([fx * u + cx, fy * v + cy], axis=1)

    def cam_from_img(self, pixels: np.ndarray) -> np.ndarray:
        """Rays (normalised coordinates, z = 1) through pixel coordinates.

        Returns
        -------
        (n, 3) float, the camera-frame direction [x/z, y/z, 1] of each pixel.
        """
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        fx, fy = self.focal
        cx, cy = self.principal_point
        u, v = self.undistort((px[:, 0] - cx) / fx, (px[:, 1] - cy) / fy)
        return np.stack([u, v, np.ones_like(u)], axis=1)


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
        Pixel coordinates (COLMAP convention); undefined where ``in_front`` is False.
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

    def __post_init__(self):
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)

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
        """(n, 3) world points to the camera frame."""
        return np.asarray(points, dtype=np.float64) @ self.R.T + self.t

    def project(self, points: np.ndarray, min_depth: float = 1e-9) -> Projection:
        """Project world points into this view, with the lens distortion.

        Parameters
        ----------
        points : (n, 3) float
            World coordinates.
        min_depth : float
            Points with camera z at or below this are "behind" the camera.
        """
        pts = np.asarray(points)
        # float32 clouds are projected in float64: 1e-6 px agreement needs it.
        pc = pts.astype(np.float64, copy=False) @ self.R.T + self.t
        depth = pc[:, 2]
        in_front = depth > min_depth
        safe = np.where(in_front, depth, 1.0)
        u, v = pc[:, 0] / safe, pc[:, 1] / safe
        u, v = self.camera.distort(u, v)
        fx, fy = self.camera.focal
        cx, cy = self.camera.principal_point
        x = fx * u + cx
        y = fy * v + cy
        in_image = in_front & (x >= 0) & (x < self.camera.width) & (y >= 0) & (y < self.camera.height)
        return Projection(np.stack([x, y], axis=1), depth, in_front, in_image)

    def rays(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World-frame rays through pixels: (origin (3,), unit directions (n, 3))."""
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
        n_focal = 1 if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "VSFM_RADIAL") else 2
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


def check_camera(camera: Camera, path, field: str | None) -> None:
    """Raise an InputError naming ``path`` and ``field`` when the camera's intrinsics are unusable."""
    msg = intrinsics_problem(camera.model, camera.width, camera.height, camera.params)
    if msg is not None:
        from sketchfit.errors import InputError

        raise InputError(path, msg, field)
