"""The scene: calibrated views plus a point cloud (FORMATS.md section 1).

A :class:`Scene` holds the views (camera + pose + image name), the cloud used
for fitting (points, colours, optional normals), the sparse tracks when the
source model has them, and lazy access to the photos.  Images are read only
when asked for, at full resolution or as cached thumbnails, so a scene with
hundreds of photos opens at once.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sketchfit.errors import InputError
from sketchfit.scene.camera import View

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp")


def _open_image(path: Path):
    """A lazily opened PIL image (only the header read), without PIL's decompression-bomb limit.

    PIL refuses images over 179 Mpx and warns over 89 Mpx; a 150 Mpx photo is legitimate
    here (the camera check already bounds the size), so on refusal the format plugin is
    called directly, which reads the same header without that check.
    """
    import warnings

    from PIL import Image

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)
        try:
            return Image.open(path)
        except Image.DecompressionBombError:
            pass
    Image.init()
    with open(path, "rb") as f:
        prefix = f.read(16)
    for fmt_id in Image.ID:
        factory, accept = Image.OPEN[fmt_id]
        if accept is None or accept(prefix):
            try:
                # Given a path, the plugin opens (and closes) the file itself (ImageFile(fp, filename=None)
                # takes a path; Pillow's registry is typed narrower).
                return factory(str(path))  # type: ignore[call-arg, arg-type]
            except Exception:
                continue
    raise OSError("cannot identify image file")


_SIGNATURES = (b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff")


def _is_file(path: Path) -> bool:
    try:
        return path.is_file()
    except OSError:  # ENAMETOOLONG and the like: no such file
        return False


def _pil_format(path: Path) -> bool:
    """True for a file that starts like a PNG or a JPEG (formats PIL reads fully)."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError:
        return False
    return any(head.startswith(s) for s in _SIGNATURES)


def _cv2_size(path: Path) -> tuple[int, int] | None:
    """OpenCV's reading of a photo PIL cannot identify (OpenCV reads the photos later): a full decode, rare."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    return None if img is None else (img.shape[1], img.shape[0])


def photo_size(path: str | Path) -> tuple[int, int] | None:
    """(width, height) of a photo from its header only (well under a millisecond), None when missing.

    Raises
    ------
    InputError
        The file exists but cannot be read, or is not an image.
    """
    path = Path(path)
    try:
        if not path.is_file():
            return None
    except OSError:  # a name longer than the file system allows (ENAMETOOLONG): no such photo
        return None
    try:
        with _open_image(path) as img:
            return int(img.size[0]), int(img.size[1])
    except PermissionError as e:
        raise InputError(path, f"cannot read the photo: {e.strerror}") from None
    except Exception:  # not identified by PIL (or a corrupt header): let OpenCV decide
        pass
    if _pil_format(path):
        # A PNG or JPEG signature that PIL cannot read is corrupt; OpenCV would only add libpng's
        # warnings on stderr before saying the same.
        raise InputError(path, "the photo cannot be read: a corrupt or empty header")
    size = _cv2_size(path)
    if size is None:
        raise InputError(path, "the photo cannot be read: not an image, or corrupt")
    return size


def decode_photo(path: str | Path) -> None:
    """Decode a photo cheaply (JPEGs at 1/8 scale) to prove it is not truncated or corrupt.

    PIL raises on a truncated JPEG, where OpenCV (which the rest of sketchfit reads
    photos with) would return the photo grey below the cut, with no error.

    Raises
    ------
    InputError
        Naming the photo.
    """
    path = Path(path)
    try:
        img = _open_image(path)
    except PermissionError as e:
        raise InputError(path, f"cannot read the photo: {e.strerror}") from None
    except Exception:
        img = None
    if img is None:
        if _pil_format(path) or _cv2_size(path) is None:
            raise InputError(path, "the photo cannot be decoded: not an image, or corrupt")
        return
    with img:
        try:
            w, h = img.size
            if img.format == "JPEG":
                img.draft("RGB", (max(1, w // 8), max(1, h // 8)))
            img.load()
        except Exception as e:  # truncated data, corrupt entropy-coded data, bad zlib stream
            why = " ".join(str(e).split())[:120] or type(e).__name__
            raise InputError(path, f"the photo cannot be decoded ({why}): corrupt or truncated") from None


def check_photos(scene: Scene, decode: bool = False, progress=None) -> dict:
    """Check the scene's photos that exist on disk against their cameras.

    Every photo's size is read from its header (about 0.1 ms a photo) and must
    equal its camera's; with ``decode`` each photo is also decoded (JPEGs at
    1/8 scale, a few milliseconds each) so that a truncated or corrupt photo
    is refused before any work.  Missing photos are allowed (``info`` lists
    them under ``images_missing``).  The GUI can call this too.

    Returns
    -------
    dict with ``checked`` (number of photos checked) and ``missing`` (names).

    Raises
    ------
    InputError
        Naming the photo and the camera (file and line or id) it disagrees with.
    """
    checked, missing = 0, []
    n = max(len(scene.views), 1)
    for k, v in enumerate(scene.views):
        path = scene.image_path(v.name)
        size = photo_size(path)
        if size is None:
            missing.append(v.name)
            continue
        cam = v.camera
        if size != (cam.width, cam.height):
            ref = v.extra.get("camera_ref") or f"camera {v.camera_id}"
            raise InputError(
                path,
                f"the photo is {size[0]}x{size[1]} pixels but its camera ({ref}) is "
                f"{cam.width}x{cam.height}: the photos must be the ones the model was "
                f"made from, at their original size",
                "size",
            )
        if decode:
            decode_photo(path)
        checked += 1
        if progress is not None:
            from sketchfit.progress import report

            report(progress, (k + 1) / n, "checking photos")
    return {"checked": checked, "missing": missing}


@dataclass
class Tracks:
    """Observations of the cloud's points in the views (sparse models only).

    Attributes
    ----------
    point : (m,) int
        Index into ``Scene.points`` of each observation.
    view : (m,) int
        Index into ``Scene.views``.
    xy : (m, 2) float
        The observed pixel (COLMAP convention).
    """

    point: np.ndarray
    view: np.ndarray
    xy: np.ndarray


class ImageCache:
    """Lazy, thread-safe photo loading with an LRU cache of full images and thumbnails."""

    def __init__(self, max_full: int = 4, max_thumbs: int = 512):
        self._full: OrderedDict[Path, np.ndarray] = OrderedDict()
        self._thumbs: OrderedDict[tuple[Path, int], np.ndarray] = OrderedDict()
        self._max_full, self._max_thumbs = max_full, max_thumbs
        self._lock = threading.Lock()

    @staticmethod
    def _read(path: Path, reduce: int = 1) -> np.ndarray:
        import cv2

        flag = {
            1: cv2.IMREAD_COLOR,
            2: cv2.IMREAD_REDUCED_COLOR_2,
            4: cv2.IMREAD_REDUCED_COLOR_4,
            8: cv2.IMREAD_REDUCED_COLOR_8,
        }[reduce]
        # COLMAP calibrates the pixels as stored: an EXIF orientation tag must not rotate them
        # (OpenCV applies it by default, and the strokes would then land on a rotated photo).
        try:
            img = cv2.imread(str(path), flag | cv2.IMREAD_IGNORE_ORIENTATION)
        except cv2.error:
            # OpenCV's reduced decode of a tiny photo (1x1) fails inside its resize: decode it whole.
            if reduce == 1:
                raise InputError(path, "the photo cannot be decoded (not an image, or corrupt)") from None
            return ImageCache._read(path, 1)
        if img is not None and img.size == 0 and reduce > 1:
            return ImageCache._read(path, 1)
        if img is None:
            if not path.exists():
                raise InputError(path, "the photo is missing on disk")
            raise InputError(path, "the photo cannot be decoded (not an image, or corrupt)")
        return np.ascontiguousarray(img[:, :, ::-1])  # BGR -> RGB

    def full(self, path: Path) -> np.ndarray:
        with self._lock:
            if path in self._full:
                self._full.move_to_end(path)
                return self._full[path]
        img = self._read(path)
        with self._lock:
            self._full[path] = img
            while len(self._full) > self._max_full:
                self._full.popitem(last=False)
        return img

    def thumbnail(self, path: Path, size: int) -> np.ndarray:
        key = (path, size)
        with self._lock:
            if key in self._thumbs:
                self._thumbs.move_to_end(key)
                return self._thumbs[key]
        import cv2

        # JPEG decoders can downscale by 2/4/8 while decoding: much faster than full decode.
        img = self._read(path, 8)
        h, w = img.shape[:2]
        if h < size and w < size:
            img = self._read(path, 1)
            h, w = img.shape[:2]
        s = size / max(h, w)
        thumb = cv2.resize(img, (max(1, int(round(w * s))), max(1, int(round(h * s)))), interpolation=cv2.INTER_AREA)
        with self._lock:
            self._thumbs[key] = thumb
            while len(self._thumbs) > self._max_thumbs:
                self._thumbs.popitem(last=False)
        return thumb


@dataclass
class Scene:
    """Calibrated photos plus a point cloud.

    Attributes
    ----------
    root : Path
        The scene folder (or the folder of the ``.nvm`` file).
    views : list of View
        The registered photos, in the model's image-id order.
    points : (n, 3) float64
        The cloud used for fitting, world frame, scene units.
    colors : (n, 3) uint8
    normals : (n, 3) float32 or None
        Only when the cloud file carries them.
    cloud_path : Path
        Where the cloud came from (a PLY, or the sparse model's points3D).
    dense : bool
        True when the cloud is a dense (MVS) cloud rather than sparse points.
    image_dir : Path
        Where image names are resolved.
    tracks : Tracks or None
        Observations of the points (sparse model cloud only).
    source : str
        ``"colmap-txt"``, ``"colmap-bin"``, ``"nvm"``, ``"bundler"`` or ``"synthetic"``.
    """

    root: Path
    views: list[View]
    points: np.ndarray
    colors: np.ndarray
    normals: np.ndarray | None = None
    cloud_path: Path | None = None
    dense: bool = False
    image_dir: Path | None = None
    tracks: Tracks | None = None
    source: str = ""
    model_path: Path | None = None
    extra: dict = field(default_factory=dict)
    _cache: ImageCache = field(default_factory=ImageCache, repr=False)

    def __post_init__(self):
        self._by_name = {v.name: i for i, v in enumerate(self.views)}

    # -- views ----------------------------------------------------------------------------
    @property
    def image_names(self) -> list[str]:
        return [v.name for v in self.views]

    def view(self, name_or_index: str | int) -> View:
        if isinstance(name_or_index, (int, np.integer)):
            return self.views[int(name_or_index)]
        try:
            return self.views[self._by_name[name_or_index]]
        except KeyError:
            raise KeyError(f"the scene has no image named {name_or_index!r}") from None

    def view_index(self, name: str) -> int:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"the scene has no image named {name!r}") from None

    def has_image(self, name: str) -> bool:
        return name in self._by_name

    def image_path(self, name: str) -> Path:
        return (self.image_dir or self.root) / name

    @property
    def images_missing(self) -> list[str]:
        return [v.name for v in self.views if not _is_file(self.image_path(v.name))]

    def image(self, name: str) -> np.ndarray:
        """The photo as (h, w, 3) uint8 RGB, loaded on first use and cached."""
        return self._cache.full(self.image_path(name))

    def thumbnail(self, name: str, size: int = 160) -> np.ndarray:
        """A (<= size, <= size, 3) uint8 RGB thumbnail, cached."""
        return self._cache.thumbnail(self.image_path(name), size)

    # -- geometry -------------------------------------------------------------------------
    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) min and max corner of the cloud."""
        return np.stack([self.points.min(axis=0), self.points.max(axis=0)])

    @property
    def diagonal(self) -> float:
        b = self.bounds
        return float(np.linalg.norm(b[1] - b[0]))

    @property
    def camera_models(self) -> list[str]:
        return sorted({v.camera.model for v in self.views})

    @property
    def n_cameras(self) -> int:
        return len({v.camera_id for v in self.views}) if self.views else 0

    def info(self) -> dict:
        """The ``sketchfit info --json`` object (FORMATS.md section 4).

        ``bounds_exact`` is False when the bounds come from a sample of the cloud file's points
        (a scene loaded with ``cloud_mode="header"`` whose file gives no bounds and has no point
        cache: :class:`~sketchfit.scene.store.CloudSummary`); ``bounds_from`` says where they came
        from (``"points"`` when every point was read).
        """
        cloud = self.cloud_path
        if cloud is not None:
            try:
                cloud = cloud.relative_to(self.root)
            except ValueError:
                pass
        summary = self.extra.get("cloud_summary")
        if summary is not None:
            n, bounds, source = int(summary.n), np.asarray(summary.bounds).tolist(), summary.bounds_from
        else:
            n, source = int(len(self.points)), "points"
            bounds = self.bounds.tolist() if len(self.points) else None
        return {
            "images": len(self.views),
            "images_missing": self.images_missing,
            "cameras": self.n_cameras,
            "camera_models": self.camera_models,
            "points": n,
            "dense": bool(self.dense),
            "cloud": None if cloud is None else Path(cloud).as_posix(),
            "bounds": bounds,
            "bounds_exact": source != "sample",
            "bounds_from": source,
        }

    def with_cloud(
        self, points: np.ndarray, colors: np.ndarray | None = None, normals: np.ndarray | None = None, **kw
    ) -> Scene:
        """A copy of this scene with another cloud (same views and image cache)."""
        s = Scene(
            self.root,
            self.views,
            np.asarray(points, dtype=np.float64),
            colors if colors is not None else np.full((len(points), 3), 200, np.uint8),
            normals,
            kw.get("cloud_path", self.cloud_path),
            kw.get("dense", self.dense),
            self.image_dir,
            None,
            self.source,
            self.model_path,
            dict(self.extra),
        )
        s._cache = self._cache
        return s
