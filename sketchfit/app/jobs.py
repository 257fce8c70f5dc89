"""The work the workspace runs through its runner: thin calls into the pipeline.

Each function takes plain values (a scene, a *snapshot* session built on the
GUI thread, indices) so the worker never reads the live session while the
artist keeps editing it.  They import the pipeline lazily: the window opens
before (and without) the fitting stack being imported.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from sketchfit import kinds
from sketchfit.session import Primitive, Session


def snapshot(session: Session, extra_primitive: Primitive | None = None) -> Session:
    """An independent session with the same (immutable) strokes, groups and primitives."""
    prims = list(session.primitives) + ([extra_primitive] if extra_primitive is not None else [])
    return Session(session.strokes, prims, session.groups.values(), path=session.path, extra=session.extra)


def load(scene_path, session_path=None):
    """Load a scene and optionally a session: ``(scene, session or None, session error or None)``.

    A broken scene raises (nothing to show); a broken session is returned as
    the error so the scene still opens.
    """
    from sketchfit.errors import InputError
    from sketchfit.scene import load_scene
    from sketchfit.session import load_session, validate_against_images

    scene = load_scene(scene_path)
    if len(scene.points) == 0:
        raise InputError(scene_path, "the scene has no points")
    session, error = None, None
    if session_path is not None:
        try:
            session = load_session(session_path)
            validate_against_images(session, scene.image_names)
        except InputError as e:
            session, error = None, e
        except (OSError, ValueError) as e:
            session, error = None, InputError(session_path, str(e))
    return scene, session, error


def load_session_for(scene, path):
    """Load and validate a session against ``scene``'s images (raises InputError)."""
    from sketchfit.session import load_session, validate_against_images

    session = load_session(path)
    if scene is not None:
        validate_against_images(session, scene.image_names)
    return session


def make_context(scene, visibility_from=None):
    """A selection cache for ``scene``, or None when it cannot be built (the selection then goes without).

    ``visibility_from``: the full cloud's context, for the level-of-detail cloud's (it borrows
    the full cloud's depth buffers, see :class:`sketchfit.selection.SelectionContext`).
    """
    from sketchfit.selection import SelectionContext

    try:
        if visibility_from is not None:
            return SelectionContext(scene, visibility_from=visibility_from)
        return SelectionContext(scene)
    except Exception:  # the cache is an optimisation
        return None


#: Fits and live selections may run at the same time in two workers; the
#: selection cache is not thread-safe, so they take turns using it.
CONTEXT_LOCK = threading.Lock()


#: The preview context (the level-of-detail cloud's) has its own lock: a preview never waits
#: for a full selection or a fit.
PREVIEW_LOCK = threading.Lock()


def select_preview(lod_scene, session: Session, group: int, context=None):
    """The live selection of ``group`` on the level-of-detail cloud (the points the 3D view shows
    at the pen lift): :func:`select` on that subset, under its own lock.

    The paper's formula on a uniform random subset of the cloud, with the full
    cloud's depth buffers (the context borrows them): measured on a 60k
    subset of a 1M-point cloud, the preview's mask equals the full
    selection's on those points at 99.99 % (tube) and 100 % (region); with the
    subset's own, coarser buffers it selected 3x too many.  Returns None (no
    preview: the full selection follows at once) while a marked view's full
    depth buffer is not built yet.
    """
    from sketchfit.selection import select_group

    strokes = session.strokes_of_group(group)
    mode = selection_mode(session, group)
    full = getattr(context, "visibility_from", None)
    if full is not None and any((s.image, True) not in full._views for s in strokes):
        return None
    with PREVIEW_LOCK:
        res = select_group(context if context is not None else lod_scene, strokes, mode=mode, estimate_normals=False)
    return display_weights(res, len(lod_scene.points)) + (res,)


def warm_view(context, name: str, lod_context=None) -> str:
    """Project the cloud into one view and build its depth buffer, ahead of the first stroke there.

    The first stroke on a view costs its projection and depth buffer (measured
    0.2-0.7 s on a 1M-point cloud, most of the pen-lift-to-highlight time);
    the window runs this when the user turns to a frame, while they start
    drawing, so the selection at the pen lift finds them cached.
    """
    if context is not None:
        with CONTEXT_LOCK:
            context.view_data(name, True)
    if lod_context is not None:  # after the full one: it borrows its depth buffer
        with PREVIEW_LOCK:
            lod_context.view_data(name, True)
    return name


def selection_mode(session: Session, group: int) -> str:
    """``"tube"`` for a group a curve-kind primitive uses, else ``"region"`` (a surface scribble).

    :func:`sketchfit.kinds.selection_mode`, as :func:`sketchfit.pipeline.selection_mode_for` (this
    module imports the pipeline only when it fits: the window opens without the fitting stack).
    """
    return kinds.selection_mode(kinds.group_kinds(session.primitives, group))


def select(scene, session: Session, group: int, context=None):
    """The live selection of ``group``: (probability (n,) float32 in [0, 1], n selected, result).

    Calls :func:`sketchfit.selection.select_group` directly with
    ``estimate_normals=False``: the highlight needs no normals, and skipping
    them keeps the pen-lift-to-highlight time short on big clouds.
    """
    from sketchfit.selection import select_group

    strokes = session.strokes_of_group(group)
    mode = selection_mode(session, group)
    with CONTEXT_LOCK:
        res = select_group(context if context is not None else scene, strokes, mode=mode, estimate_normals=False)
    return display_weights(res, len(scene.points)) + (res,)


def display_weights(res, n: int) -> tuple[np.ndarray, int]:
    """Per-point highlight strength in [0, 1] and the selected count, from a SelectionResult.

    The result's ``probability`` is normalised over the cloud (it sums to 1),
    so it is not a display scale.  The strength is read from ``log_score``
    against the selection ``threshold`` instead: selected points get 0.55 to 1
    (by how far above the threshold they are, the 90th percentile reaching 1),
    unselected ones fade as ``0.3 exp(log_score - threshold)``: a soft halo
    where the artist's strokes almost reach.
    """
    mask = getattr(res, "mask", None)
    mask = np.asarray(mask, bool) if mask is not None and np.shape(mask) == (n,) else None
    ls, thr = getattr(res, "log_score", None), getattr(res, "threshold", None)
    if ls is not None and np.shape(ls) == (n,) and thr is not None and np.isfinite(thr) and mask is not None:
        d = np.nan_to_num(np.asarray(ls, np.float64) - float(thr), nan=-50.0, neginf=-50.0, posinf=50.0)
        top = np.percentile(d[mask], 90) if mask.any() else 1.0
        above = np.clip(d / max(top, 1e-9), 0.0, 1.0)
        below = 0.3 * np.exp(np.clip(d, -50.0, 0.0))
        w = np.where(mask, 0.55 + 0.45 * above, below).astype(np.float32)
        return w, int(mask.sum())
    if mask is not None:
        return mask.astype(np.float32), int(mask.sum())
    return np.zeros(n, np.float32), 0


def fit(scene, session: Session, index: int, context=None, progress=None):
    """Fit primitive ``index`` of the snapshot ``session`` (a FitResult; never raises InputError)."""
    from sketchfit.errors import InputError
    from sketchfit.fitting.result import FitResult
    from sketchfit.pipeline import fit_primitive

    kind = session.primitives[index].kind
    try:
        if context is None:
            return fit_primitive(scene, session, index, context=None, progress=progress)
        with CONTEXT_LOCK:
            return fit_primitive(scene, session, index, context=context, progress=progress)
    except InputError as e:
        return FitResult.failure(kind, e.message if e.message else str(e))


def close(scene, results, depth=None, progress=None):
    """The closure of the fitted ``results`` (a ClosureResult); ``depth`` None: the solver's default."""
    from sketchfit.pipeline import close_results

    fitted = [r for r in results if r is not None and r.ok]
    return close_results(scene, fitted, depth=None if depth is None else int(depth), progress=progress)


def export(out_dir, session: Session, results, closed=None, scene=None, progress=None):
    """Write the FORMATS.md files into ``out_dir`` (atomically); returns the folder.

    ``results`` align with ``session.primitives``; an unfitted primitive (None)
    is reported as a failed fit, as ``sketchfit fit`` would report it.
    ``closed`` is the ClosureResult (or None: no ``closed.ply``).
    """
    from sketchfit.fitting.result import FitResult
    from sketchfit.pipeline import export_results

    out_dir = Path(out_dir)
    results = [
        r if r is not None else FitResult.failure(p.kind, "not fitted") for p, r in zip(session.primitives, results)
    ]
    export_results(out_dir, session, results, closed, scene=scene)
    return out_dir


def export_textured(path, mesh, scene, texture_size=None, progress=None):
    """The closed mesh with a texture baked from the photos, written to ``path`` (.glb / .obj,
    atomically); returns the files written."""
    from sketchfit.closure.texture import DEFAULT_TEXTURE_SIZE
    from sketchfit.closure.texture import export_textured as _export

    vc = getattr(mesh.visual, "vertex_colors", None)
    vc = np.asarray(vc)[:, :3] if vc is not None and len(vc) == len(mesh.vertices) else None
    return _export(
        Path(path),
        mesh,
        scene,
        texture_size=int(texture_size or DEFAULT_TEXTURE_SIZE),
        vertex_colours=vc,
        up="y",  # glTF is Y-up; the rotation is a root node's (as ``sketchfit fit`` writes it)
        progress=progress,
    )


#: the texture side File > Export USD bakes (texels), as ``sketchfit fit --texture`` does
USD_TEXTURE_SIZE = 2048


def export_usd(path, scene, results, mesh=None, progress=None):
    """A USD stage of the fits (``results`` in the session's order), the closed ``mesh`` with a
    texture baked from the photos when there is one, and the cameras; returns the files written.

    :func:`sketchfit.closure.usd.export_usd` with the window's choices: Y-up, 1 metre per unit
    (COLMAP and NVM carry no unit), the bake only with a closed mesh to put it on.
    """
    from sketchfit.closure.usd import export_usd as _export

    texture = USD_TEXTURE_SIZE if mesh is not None else None
    return _export(Path(path), scene, list(results), mesh, texture=texture, progress=progress)


def load_cloud(scene_path, cloud_path, progress=None):
    """The scene at ``scene_path`` with the cloud of ``cloud_path`` (PLY, LAS, LAZ or E57) instead
    of its own: ``load_scene(scene_path, cloud=cloud_path)``, as ``--cloud FILE`` does.

    The readers take no progress: the fraction moves at the steps (reading, then checked), and a
    Cancel pressed while the file is read takes effect when it is read (Cancelled, nothing
    installed).  Raises InputError naming the cloud file and field.
    """
    from sketchfit.progress import report
    from sketchfit.scene import load_scene

    report(progress, 0.0, f"reading {Path(cloud_path).name}")
    scene = load_scene(Path(scene_path), cloud=Path(cloud_path))
    report(progress, 1.0, f"{len(scene.points):,} points")
    return scene


def reconstruct(photos_dir, out_dir, progress=None):
    """Structure from motion from ``photos_dir`` into the scene folder ``out_dir`` (a ReconstructResult).

    Raises InputError (bad folder, too few photos, nothing registered) or
    Cancelled; ``out_dir`` is written atomically, so neither leaves it half-written.
    """
    from sketchfit.mvs import reconstruct_scene

    return reconstruct_scene(Path(photos_dir), Path(out_dir), progress=progress)


def densify(scene_dir, resolution=None, neighbours=None, progress=None):
    """Dense stereo for ``scene_dir``, then the scene loaded again: ``(DensifyResult, scene)``.

    The reload happens here, in the worker, so the GUI thread only swaps the
    scene in: ``SCENE/dense/fused.ply`` is the loader's first choice of cloud
    (FORMATS.md), so the loaded scene shows the new dense cloud.  Raises
    InputError or Cancelled (``densify_scene`` writes nothing then).
    """
    from sketchfit.mvs import densify_scene

    result = densify_scene(Path(scene_dir), resolution=resolution, neighbours=neighbours, progress=progress)
    # No progress check from here on: the cloud is written, so a late Cancel
    # must not report "cancelled" for work that landed on disk.
    scene, _, _ = load(Path(scene_dir))
    return result, scene
