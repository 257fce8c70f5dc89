"""Structure from motion on the CPU with pycolmap: photos in, a FORMATS.md scene out.

``sketchfit reconstruct PHOTOS_DIR --out SCENE`` writes

    SCENE/images/      the registered photos (hard links where possible, else copies)
    SCENE/sparse/0/    COLMAP text model (cameras, images, points3D; rigs, frames)

Steps: SIFT features (``pycolmap.extract_features``), matching (exhaustive
under :data:`EXHAUSTIVE_MAX` photos, sequential with quadratic overlap above:
photo sets that large are usually walks around the object, taken in order),
then incremental mapping.  The cameras keep COLMAP's SIMPLE_RADIAL model (photos
share a camera when COLMAP's AUTO mode finds the same size and EXIF focal
length, else one camera each), since sketchfit projects with the lens distortion; no
undistortion is written.

Photos that cannot be decoded, that yield no features, or that do not register
(a blank frame, an unrelated photo) are reported by name and left out; fewer
than 2 usable photos, or no model at all, is an :class:`InputError`.

Determinism: the mapper runs single-threaded with a fixed random seed (its
RANSAC and image ordering are then repeatable); feature extraction and matching
are deterministic per image/pair and may use both cores.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path

from sketchfit.errors import Cancelled, InputError
from sketchfit.progress import Progress, report
from sketchfit.scene.scene import IMAGE_EXTENSIONS

EXHAUSTIVE_MAX = 50


@dataclass
class ReconstructResult:
    """What :func:`reconstruct_scene` did.

    Attributes
    ----------
    scene : Path
        The written scene folder.
    registered : list of str
        Photo names (relative to the photos folder) in the model.
    left_out : dict of str -> str
        Photo name -> why it was left out.
    n_points : int
        Sparse points in the model.
    mean_reprojection_error : float
        Pixels.
    """

    scene: Path
    registered: list = field(default_factory=list)
    left_out: dict = field(default_factory=dict)
    n_points: int = 0
    mean_reprojection_error: float = float("nan")

    def __bool__(self) -> bool:
        return len(self.registered) >= 2


def list_photos(photos_dir: Path, exclude: Path | None = None) -> list[str]:
    """Image files under ``photos_dir`` (sub-folders too), as sorted POSIX relative names."""
    names = []
    for p in sorted(photos_dir.rglob("*")):
        if not p.is_file() or p.suffix.lower() not in IMAGE_EXTENSIONS:
            continue
        rel = p.relative_to(photos_dir)
        if any(part.startswith(".") for part in rel.parts):
            continue
        if exclude is not None:
            try:
                p.resolve().relative_to(exclude.resolve())
                continue
            except ValueError:
                pass
        names.append(rel.as_posix())
    return names


def _decodable(path: Path) -> bool:
    import cv2

    # a reduced decode is enough to tell a photo from a corrupt or foreign file
    img = cv2.imread(str(path), cv2.IMREAD_REDUCED_GRAYSCALE_8)
    return img is not None and img.size > 0


def _run_cancellable(fn, progress: Progress | None, token, poll: float = 0.1):
    """Run ``fn()`` in a worker thread; cancel the pycolmap ``token`` when ``progress`` is cancelled."""
    if progress is None:
        return fn()
    box: dict = {}

    def work():
        try:
            box["value"] = fn()
        except BaseException as e:  # re-raised in the caller's thread
            box["error"] = e

    th = threading.Thread(target=work, daemon=True)
    th.start()
    while th.is_alive():
        th.join(poll)
        if progress.cancelled:
            token.cancel()
    progress.check()
    if "error" in box:
        raise box["error"]
    return box.get("value")


def reconstruct_scene(
    photos_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    progress: Progress | None = None,
    *,
    camera_model: str = "SIMPLE_RADIAL",
    max_image_size: int = 3200,
    seed: int = 0,
) -> ReconstructResult:
    """Structure from motion: register the photos of ``photos_dir`` and write a scene to ``out_dir``.

    Parameters
    ----------
    photos_dir : path
        A folder of photos (sub-folders are included; names keep them).
    out_dir : path
        The scene folder to write (``images/``, ``sparse/0/``); written
        atomically: on an error or cancellation nothing is left half-written.
    progress : Progress, optional
        Fractions and messages; ``cancel()`` stops the current pycolmap stage.
    camera_model : str
        COLMAP camera model of the new cameras.
    max_image_size : int
        Photos are downscaled to this longest side for feature extraction.
    seed : int
        The mapper's random seed.

    Returns
    -------
    ReconstructResult

    Raises
    ------
    InputError
        The folder is missing, holds fewer than 2 usable photos, or no two
        photos could be registered together.
    """
    import pycolmap

    from sketchfit.io.atomic import atomic_dir

    photos_dir, out_dir = Path(photos_dir), Path(out_dir)
    if not photos_dir.is_dir():
        raise InputError(photos_dir, "not a folder of photos")
    names = list_photos(photos_dir, exclude=out_dir if out_dir.exists() else None)
    left_out: dict[str, str] = {}
    usable = []
    for name in names:
        if _decodable(photos_dir / name):
            usable.append(name)
        else:
            left_out[name] = "cannot be decoded as an image"
    if len(usable) < 2:
        found = f"{len(names)} image file(s)" + (f", {len(names) - len(usable)} unreadable" if left_out else "")
        raise InputError(photos_dir, f"structure from motion needs at least 2 usable photos; found {found}")
    report(progress, 0.0, f"{len(usable)} photos")

    token = pycolmap.CancellationToken()
    old_level = pycolmap.logging.minloglevel
    # quiet: the progress bar tells the rest, and failures come back as one InputError line
    # (FORMATS.md: bad input prints one line on stderr)
    pycolmap.logging.minloglevel = 3
    try:
        with tempfile.TemporaryDirectory(prefix="sketchfit-sfm-") as tmp:
            db = Path(tmp) / "database.db"
            reader = pycolmap.ImageReaderOptions()
            reader.camera_model = camera_model
            ext = pycolmap.FeatureExtractionOptions()
            ext.max_image_size = max_image_size
            ext.num_threads = 2
            report(progress, 0.02, "extracting SIFT features")
            _run_cancellable(
                lambda: pycolmap.extract_features(
                    db,
                    photos_dir,
                    image_names=usable,
                    camera_mode=pycolmap.CameraMode.AUTO,
                    reader_options=reader,
                    extraction_options=ext,
                    device=pycolmap.Device.cpu,
                    cancellation_token=token,
                ),
                progress,
                token,
            )

            database = pycolmap.Database.open(str(db))
            try:
                id_of = {im.name: im.image_id for im in database.read_all_images()}
                for name in usable:
                    if name not in id_of or database.num_keypoints_for_image(id_of[name]) == 0:
                        left_out[name] = "no features (blank or featureless photo)"
            finally:
                database.close()

            mopt = pycolmap.FeatureMatchingOptions()
            mopt.num_threads = 2
            report(progress, 0.3, f"matching ({'exhaustive' if len(usable) < EXHAUSTIVE_MAX else 'sequential'})")
            if len(usable) < EXHAUSTIVE_MAX:
                _run_cancellable(
                    lambda: pycolmap.match_exhaustive(
                        db, matching_options=mopt, device=pycolmap.Device.cpu, cancellation_token=token
                    ),
                    progress,
                    token,
                )
            else:
                pair = pycolmap.SequentialPairingOptions()
                pair.overlap = 15
                pair.quadratic_overlap = True
                _run_cancellable(
                    lambda: pycolmap.match_sequential(
                        db,
                        matching_options=mopt,
                        pairing_options=pair,
                        device=pycolmap.Device.cpu,
                        cancellation_token=token,
                    ),
                    progress,
                    token,
                )

            opts = pycolmap.IncrementalPipelineOptions()
            opts.num_threads = 1
            opts.random_seed = seed
            opts.mapper.random_seed = seed
            opts.triangulation.random_seed = seed
            opts.min_model_size = 2
            opts.extract_colors = True
            n_reg = [0]
            n_try = len(usable) - sum(1 for n in usable if n in left_out)

            def next_image():
                # called by the mapper (in the worker thread) each time a photo registers
                n_reg[0] += 1
                try:
                    report(
                        progress, 0.55 + 0.4 * min(1.0, n_reg[0] / max(1, n_try)), f"registered {n_reg[0]} / {n_try}"
                    )
                except Cancelled:  # an exception cannot cross pycolmap's C++: stop it through the token
                    token.cancel()

            report(progress, 0.55, "incremental mapping")
            sparse = Path(tmp) / "sparse"
            sparse.mkdir()
            models = _run_cancellable(
                lambda: pycolmap.incremental_mapping(
                    db, photos_dir, sparse, options=opts, next_image_callback=next_image, cancellation_token=token
                ),
                progress,
                token,
            )
            if progress is not None:
                progress.check()
            if not models:
                raise InputError(
                    photos_dir,
                    "structure from motion failed: no two photos could be "
                    "registered together (too little overlap or texture)",
                )
            rec = max(models.values(), key=lambda r: (r.num_reg_images(), r.num_points3D()))
            registered = sorted(rec.images[i].name for i in rec.reg_image_ids())
            for name in usable:
                if name not in registered and name not in left_out:
                    left_out[name] = "did not register (too few matches with the other photos)"
            if len(registered) < 2:
                raise InputError(photos_dir, "structure from motion registered fewer than 2 photos")
            report(progress, 0.96, "writing the scene")
            with atomic_dir(out_dir) as tmp_out:
                model_dir = tmp_out / "sparse" / "0"
                model_dir.mkdir(parents=True)
                rec.write_text(str(model_dir))
                for name in registered:
                    src, dst = photos_dir / name, tmp_out / "images" / name
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    try:
                        os.link(src, dst)
                    except OSError:
                        shutil.copy2(src, dst)
            result = ReconstructResult(
                out_dir,
                registered,
                dict(sorted(left_out.items())),
                int(rec.num_points3D()),
                float(rec.compute_mean_reprojection_error()),
            )
    finally:
        pycolmap.logging.minloglevel = old_level
    report(progress, 1.0, f"{len(result.registered)} photos registered")
    return result


def run_reconstruct(args) -> int:
    """The ``sketchfit reconstruct PHOTOS_DIR --out SCENE`` command: returns the exit code."""
    from sketchfit.io.outdir import OutputDir, watch
    from sketchfit.progress import TqdmProgress

    # Before any work: SCENE a file, its parent a file, a read-only or full disk, another run's lock.
    # reconstruct_scene writes through atomic_dir (a merge into SCENE), which shares this lock.
    out = OutputDir(args.out, replace=False, inputs=[args.photos])
    out.open()
    try:
        prog = TqdmProgress("reconstruct", disable=None)
        watch(prog)
        try:
            res = reconstruct_scene(args.photos, args.out, progress=prog)
        except OSError as e:  # ENOSPC, EIO, a quota...: one line naming the file
            raise InputError(e.filename or args.out, f"{e.strerror or e}") from None
        finally:
            prog.close()
    finally:
        out.abort()  # its own temporary was never used: remove it, release the lock
    for name, why in res.left_out.items():
        print(f"left out {name}: {why}", file=sys.stderr)
    print(
        f"wrote {res.scene}: {len(res.registered)} photos registered, {len(res.left_out)} left out, "
        f"{res.n_points} points, mean reprojection error {res.mean_reprojection_error:.3f} px",
        file=sys.stderr,
    )
    return 0
