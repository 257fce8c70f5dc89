"""The pipeline shared by the GUI and ``sketchfit fit``: select, fit, close, export.

FORMATS.md section 3 is the contract for what :func:`export_results` writes.
Nothing here imports Qt or VTK; the GUI calls these functions from worker
threads with a :class:`~sketchfit.progress.Progress` it can cancel.
"""

from __future__ import annotations

import json
import os
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sketchfit.errors import Cancelled, InputError
from sketchfit.fitting import FitResult, fit_curves, fit_surface
from sketchfit.kinds import KINDS, group_kinds, refine_args, refine_kind, selection_mode
from sketchfit.progress import Progress, report

if TYPE_CHECKING:
    from sketchfit.closure import ClosureResult

#: fewer selected points than this and a whole-surface fit is refused (10 quadric parameters, with margin)
MIN_POINTS = 10


def selection_mode_for(session, group: int) -> str:
    """``"tube"`` when a curve kind uses the group, else ``"region"`` (:func:`sketchfit.kinds.selection_mode`)."""
    return selection_mode(group_kinds(session.primitives, group))


def select_for_group(scene, session, group: int, *, mode: str | None = None, context=None, progress=None):
    """Select the cloud points under one group's strokes.

    A group a whole-surface primitive uses is refined against that primitive
    (:func:`sketchfit.kinds.refine_kind`: not when a curve kind shares it): the selection
    is given the kind's fitter, distance and region-of-interest functions (it imports no fitter).

    Returns
    -------
    sketchfit.selection.SelectionResult
    """
    from sketchfit.selection import select_group

    strokes = session.strokes_of_group(group)
    mode = mode or selection_mode_for(session, group)
    kw = {"mode": mode, "progress": progress, **refine_args(refine_kind(group_kinds(session.primitives, group)))}
    if context is not None:
        kw["context"] = context
    return select_group(scene, strokes, **kw)


def fit_primitive(
    scene, session, index: int, *, context=None, progress: Progress | None = None, selections: dict | None = None
) -> FitResult:
    """Select the points of primitive ``index``'s groups, fit it, and check that the fit is plausible.

    Never raises on a failed fit: returns a falsy FitResult whose reason
    names the primitive and what went wrong (no strokes, too few points,
    degenerate geometry, ...) and what to do, and whose ``extra["advice"]``
    is that advice alone, in the window's terms.  A fit its points or the
    scene cannot support (a flat scribble fitted as a 7 m ellipsoid) is
    refused too (:func:`sketchfit.fitting.guards.check_plausible`).

    Parameters
    ----------
    selections : dict, optional
        group -> SelectionResult cache shared between primitives (filled in).
    """
    from sketchfit.fitting import guards

    prim = session.primitives[index]
    kind = prim.kind
    where = f"primitives[{index}]"
    spec = KINDS.get(kind)
    if spec is None:
        return guards.refuse(kind, f"{where}: unknown kind {kind!r}", "Pick a kind in the kind box.")
    if len(prim.groups) != spec.n_groups:
        return guards.refuse(
            kind,
            f"{where}: {kind} takes {spec.n_groups} group(s) ({', '.join(spec.roles)}), got {len(prim.groups)}",
            _PENS_ADVICE,
        )
    sels = []
    for g in prim.groups:
        if not session.strokes_of_group(g):
            return guards.refuse(
                kind, f"{where}: group {g} has no strokes", "Draw with this pen on two or three photos first."
            )
        if selections is not None and g in selections:
            sel = selections[g]
        else:
            sel = select_for_group(scene, session, g, context=context)
            if selections is not None:
                selections[g] = sel
        if not sel or len(sel.indices) < MIN_POINTS:
            why = getattr(sel, "reason", "") or ""
            r = guards.refuse(
                kind,
                f"{where}: group {g}: too few selected points "
                f"({len(sel.indices)}, need {MIN_POINTS}){'; ' + why if why else ''}",
                guards.ADVICE_FEW,
                len(sel.indices),
            )
            r.extra["input_error"] = True
            return r
        sels.append(sel)
    report(progress, 0.5, f"fitting {kind}")
    params = dict(prim.params or {})
    try:
        if spec.whole_surface:
            s = sels[0]
            result = fit_surface(kind, scene.points[s.indices], s.normals, **params)
            if spec.evidence_ref is not None and params.get("trim", True):
                # Beyond the paper's min/max trim: keep what no camera could see (an unseen dome top
                # is the hole to fill), cut what the cameras saw empty or what lies buried in other
                # geometry.  The kinds with a closed surface to trim (kinds.Kind.evidence_ref); see
                # sketchfit.fitting.evidence.
                from sketchfit.fitting.evidence import evidence_trim_result

                result = evidence_trim_result(result, scene, scene.points[s.indices])
        else:
            a, b = sels
            if params.pop("trace", True):
                params["curve_hook"] = _stroke_tracer(scene, session, prim.groups)
            result = fit_curves(kind, scene.points[a.indices], scene.points[b.indices], a.normals, b.normals, **params)
    except InputError as e:  # a bad params value: only the session file sets them
        result = guards.refuse(kind, f"{_param_field(where, e.field)}: {e.message}", guards.ADVICE_PARAMS)
    except Exception as e:  # a fitter bug must not take the session down: report it as a failed fit
        result = guards.refuse(
            kind,
            f"{where}: {type(e).__name__}: {e}",
            "Fit again; if it fails again, save the session and report the error.",
        )
    if result:
        # The fit answers the question asked; whether its points and the scene support it is a second
        # question (a flat scribble fitted as an ellipsoid is a valid, 7 m quadric).
        result = guards.check_plausible(result, np.concatenate([scene.points[s.indices] for s in sels]), scene.diagonal)
    if not result:
        result.extra.setdefault("advice", guards.ADVICE_MORE_STROKES.get(kind, guards.ADVICE_FEW))
    if not result and not result.reason.startswith(where):
        result.reason = f"{where}: {result.reason}"
    result.extra["selections"] = [s.indices for s in sels]
    return result


def _kind_list(names) -> str:
    names = list(names)
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"


_PENS_ADVICE = (
    f"{_kind_list(k for k, s in KINDS.items() if s.n_groups == 1).capitalize()} take one pen; "
    f"{_kind_list(k for k, s in KINDS.items() if s.n_groups == 2)} take two, one per curve."
)


def _param_field(where: str, field: str | None) -> str:
    """A fitter's ``primitives[].params.KEY`` (or ``params.KEY``) as ``primitives[i].params.KEY``."""
    if not field:
        return where
    if field.startswith("primitives[]"):
        return where + field[len("primitives[]") :]
    return f"{where}.{field}"


def _stroke_tracer(scene, session, groups):
    """The curve hook that trims each fitted edge curve to its strokes and extends it along them.

    Beyond the paper: the points a tube selects stop short of the traced edge
    wherever the cloud has a hole or sees the edge at a grazing angle; the
    strokes in two or more views still say where it runs
    (:mod:`sketchfit.selection.trace`).  ``params.trace = false`` in a session
    turns it off.
    """
    from sketchfit.selection.edges import EDGE_MIN_MOVED, edge_window, snap_to_boundary
    from sketchfit.selection.trace import trace_curve_on_strokes, tube_radius

    def hook(i, curve):
        strokes = session.strokes_of_group(groups[i])
        edge: dict = {}
        try:
            # Onto the boundary of the surface the cloud shows beside it (selection.edges): the
            # tube's points lie on one side of a free edge or a corner, and the curve inside.
            R, noise = edge_window(curve, scene.points, tube_radius(curve, strokes, scene.view))
            snap = snap_to_boundary(curve, scene.points, scene.normals, radius=R, noise=noise)
            edge = {"edge_radius": float(R), "edge_moved": float(snap.moved.mean())}
            if snap.moved.mean() >= EDGE_MIN_MOVED:
                curve = snap.curve
                edge["edge_shift_median"] = float(np.median(snap.shift[snap.moved]))
        except Exception as e:  # the snap only improves a curve: never lose the fit to it
            edge = {"edge_error": f"{type(e).__name__}: {e}"}
        try:
            r = trace_curve_on_strokes(curve, strokes, scene.view)
        except Exception as e:  # the tracing only improves a curve: never lose the fit to it
            return curve, {"error": f"{type(e).__name__}: {e}", **edge}
        return r.curve, {"trimmed": list(r.trimmed), "extended": list(r.extended), **r.info, **edge}

    return hook


def close_results(
    scene,
    results: list[FitResult],
    *,
    depth: int | None = None,
    colour: bool = True,
    progress: Progress | None = None,
    threads: int = 1,
):
    """Close the successful primitives' meshes into one mesh, coloured from the photos.

    ``threads``: the Poisson solver's OpenMP threads (1 in the GUI, which needs the other core;
    the command line uses every core: depth 9, 300k samples, 2 cores: 24.6 s against 30 s).

    Returns
    -------
    sketchfit.closure.ClosureResult
    """
    from sketchfit.closure import close_primitives, colour_mesh

    meshes = [r.mesh for r in results if r and r.mesh is not None]
    kw: dict = {} if depth is None else {"depth": depth}
    closed = close_primitives(meshes, progress=progress.sub(0.0, 0.8) if progress else None, threads=threads, **kw)
    if closed and colour:
        mesh: Any = closed.mesh  # (its .visual is typed as a union; this one has vertex colours)
        cols = colour_mesh(mesh, scene, progress=progress.sub(0.8, 1.0) if progress else None)
        mesh.visual.vertex_colors = np.column_stack([cols, np.full(len(cols), 255, np.uint8)])
    return closed


def primitive_file_name(index: int, kind: str) -> str:
    return f"{index:03d}_{kind}.ply"


#: report.json's ``format`` and ``version`` (FORMATS.md section 3); sketchfit.io.outdir accepts
#: a folder holding such a report (or an older one, without these keys) as a sketchfit output
REPORT_FORMAT, REPORT_VERSION = "sketchfit-report", 1
#: report.json's ``units_note`` when the scene does not know its unit (``units`` is then null)
UNITS_UNKNOWN = (
    "unknown: the scene's model carries no scale (structure from motion fixes it only up to a factor); "
    "lengths are in the model's own units, metres only if the model was scaled to metres"
)
#: the ``fit`` options recorded in report.json's ``settings`` when the command line has them
FIT_SETTINGS = ("no_close", "depth", "cloud", "up", "usd")


def report_json(rep: dict) -> str:
    """The text of report.json, which ``fit --json`` also prints: the same bytes."""
    return json.dumps(rep, indent=2) + "\n"


def describe_scene(scene) -> dict:
    """report.json's ``units`` (and ``units_note``) and ``frame``: what the scene model knows.

    ``units`` is a unit symbol (``"m"``) when the scene's loader knows it
    (``scene.extra["units"]``), else null, and ``units_note`` says why.  ``frame``: positions
    are in the scene model's own world frame, right-handed (COLMAP's and VisualSFM's);
    ``source`` the model's format, ``model`` its path relative to the scene; ``up`` the
    world's up direction as the cameras' level horizons give it
    (:func:`sketchfit.geometry.frames.world_up`; ``up_source`` "cameras"), or null when
    the cameras do not agree on one.  An estimate: a model is not aligned to gravity.
    """
    from sketchfit.geometry.frames import world_up

    units = scene.extra.get("units") if isinstance(getattr(scene, "extra", None), dict) else None
    out: dict = {"units": units} if units else {"units": None, "units_note": UNITS_UNKNOWN}
    up = world_up([v.R for v in scene.views]) if scene.views else None
    model = getattr(scene, "model_path", None)
    if model is not None:
        try:
            model = Path(model).relative_to(scene.root)
        except ValueError:
            pass
    out["frame"] = {
        "source": scene.source or None,
        "model": None if model is None else Path(model).as_posix(),
        "handedness": "right",
        "up": None if up is None else [round(float(x), 6) for x in up],
        "up_source": None if up is None else "cameras",
    }
    return out


def build_report(
    session,
    results: list[FitResult],
    closed=None,
    timings: dict | None = None,
    *,
    scene=None,
    inputs: dict | None = None,
    settings: dict | None = None,
) -> dict:
    """The ``report.json`` object of FORMATS.md section 3.

    ``inputs``: ``{"scene": path, "session": path}`` as the user gave them (default: the
    scene's root and the session's file); written as given and, under ``resolved``, absolute.
    ``settings``: the options the outputs depend on (``depth``, ``texture``, ...).
    """
    from sketchfit import __version__

    out: dict = {"format": REPORT_FORMAT, "version": REPORT_VERSION, "sketchfit_version": __version__}
    given = {"scene": getattr(scene, "root", None), "session": getattr(session, "path", None), **(inputs or {})}
    given = {k: None if v is None else os.fspath(v) for k, v in given.items()}
    out.update(given)
    out["resolved"] = {k: None if v is None else str(Path(v).resolve()) for k, v in given.items()}
    if scene is not None:
        cloud = scene.info()["cloud"] if getattr(scene, "cloud_path", None) is not None else None
        out["cloud"] = cloud
        out.update(describe_scene(scene))
    out["settings"] = dict(settings or {})
    prims = []
    for i, (p, r) in enumerate(zip(session.primitives, results)):
        entry = {"index": i, "kind": p.kind, "groups": list(p.groups)}
        entry.update({k: v for k, v in r.to_report().items() if k != "kind"})
        if r and r.mesh is not None:
            entry["mesh"] = f"primitives/{primitive_file_name(i, p.kind)}"
        prims.append(entry)
    out["primitives"] = prims
    if closed is not None and closed:
        m = closed.mesh
        out["closed"] = {
            "vertices": int(len(m.vertices)),
            "faces": int(len(m.faces)),
            "watertight": bool(m.is_watertight),
        }
    elif closed is not None:
        out["closed"] = {"vertices": 0, "faces": 0, "error": closed.reason}
    out["timings_s"] = {k: round(float(v), 4) for k, v in (timings or {}).items()}
    return out


def export_results(
    out_dir,
    session,
    results: list[FitResult],
    closed=None,
    timings: dict | None = None,
    scene=None,
    colour_primitives: bool = True,
    texture: str | None = None,
    texture_size: int | None = None,
    progress: Progress | None = None,
    inputs: dict | None = None,
    settings: dict | None = None,
    usd: bool = False,
    up: str = "y",
) -> dict:
    """Write FORMATS.md section 3's files into ``out_dir`` atomically (temp folder, then swap).

    ``out_dir`` is a path, or an open :class:`sketchfit.io.outdir.OutputDir` (``sketchfit fit``
    opens it before any work and commits it itself).  For a path, the folder is checked, locked
    and written here; either way the new folder replaces the old one as a whole (no file of an
    earlier export survives), and a folder that does not look like a sketchfit output (not empty,
    no sketchfit ``report.json``) is refused with an :class:`InputError` rather than deleted.  An
    OSError while writing (disk full, ...) is raised as an InputError naming the output; the old
    folder is then untouched.

    ``texture`` ("obj" or "glb", an extension of FORMATS.md): also the closed mesh with a texture
    baked from the photos, ``closed.obj`` (+ ``closed.mtl``, ``closed.png``) or ``closed.glb``
    (:func:`sketchfit.closure.texture.export_textured`).  If that fails, everything else is still
    written and ``report["closed"]["texture_error"]`` says why (a full disk, though, fails the whole export).

    ``inputs`` and ``settings``: the report's (:func:`build_report`); ``texture`` and its
    ``texture_size`` (the default filled in) are added to ``settings`` here.

    ``usd``: also ``scene.usdc`` (:func:`sketchfit.closure.usd.export_usd`: the primitives as UsdGeom
    prims beside their meshes, the closed mesh, with the .glb/.obj's bake as its material, and the
    cameras; ``scene_texture.png`` beside it).  ``up`` ("y" or "z"): the .glb's and the stage's up
    axis, a rotation at their root node (:mod:`sketchfit.geometry.upaxis`), described in
    ``report["output_frame"]``; a USD failure is ``report["usd_error"]`` as the texture's is.

    Returns the report dict that was written.
    """
    from sketchfit.io.outdir import OutputDir

    def write_into(out) -> None:
        """The files into the open OutputDir ``out``'s temporary folder."""
        from sketchfit.io.ply import write_mesh_ply

        tmp = Path(out.tmp)
        baked = None  # the texture's (atlas, image), for the USD stage too
        try:
            (tmp / "primitives").mkdir(parents=True, exist_ok=True)
            for i, (p, r) in enumerate(zip(session.primitives, results)):
                if not r or r.mesh is None:
                    continue
                cols = None
                if scene is not None and colour_primitives:
                    try:
                        from sketchfit.closure import colour_mesh

                        cols = colour_mesh(r.mesh, scene)
                    except Exception:  # colours are a nicety; the geometry must still be written
                        cols = None
                write_mesh_ply(tmp / "primitives" / primitive_file_name(i, p.kind), r.mesh, colors=cols)
            if closed is not None and closed:
                write_mesh_ply(tmp / "closed.ply", closed.mesh)
                if texture and scene is not None:
                    baked = _export_texture(tmp, closed.mesh, scene, texture, texture_size, rep, progress, up)
            if usd:
                _export_usd(tmp, scene, results, closed.mesh if closed else None, baked, up, rep)
            (tmp / "report.json").write_text(report_json(rep))
        except OSError as e:  # ENOSPC, EIO, a quota...: one line naming the output, never a traceback
            import re

            what = "its files"
            if e.filename:
                f = Path(os.fspath(e.filename))
                name = re.sub(r"^\.(.+)\.[^.]+\.tmp$", r"\1", f.name)  # io.ply's temporaries
                name = re.sub(r"^\.(.+)\.tmp-[0-9a-f]+(\.[^.]*)?$", r"\1\2", name)  # atomic_path's
                try:
                    what = (f.parent.relative_to(tmp) / name).as_posix()
                except ValueError:
                    what = str(f.parent / name)
            raise InputError(
                out.shown, f"cannot write {what}: {e.strerror or e}; nothing was changed there", out.option
            ) from None

    from sketchfit.closure.atlas import DEFAULT_TEXTURE_SIZE

    used = {"texture": texture, "texture_size": (texture_size or DEFAULT_TEXTURE_SIZE) if texture else None}
    rep = build_report(
        session, results, closed, timings, scene=scene, inputs=inputs, settings={**(settings or {}), **used}
    )
    if texture not in (None, "obj", "glb"):
        raise InputError(None, f"unknown texture format {texture!r} (obj or glb)", "texture")
    if up not in ("y", "z"):
        raise InputError(None, f"unknown up axis {up!r} (y or z)", "up")
    if isinstance(out_dir, OutputDir):
        write_into(out_dir)
        return rep
    read = [p for p in (getattr(scene, "root", None), getattr(session, "path", None)) if p is not None]
    with OutputDir(Path(out_dir), replace=True, option=None, inputs=read) as out:
        write_into(out)
    return rep


def _export_texture(folder: Path, mesh, scene, fmt: str, size: int | None, rep: dict, progress, up: str = "y"):
    """The textured closed mesh into ``folder``; records the files (or the error) and time in ``rep``.

    Returns the bake, ``(atlas, image)``, or None when it failed."""
    from sketchfit.closure.texture import DEFAULT_TEXTURE_SIZE, bake, export_textured

    t0 = time.perf_counter()
    vc = getattr(mesh.visual, "vertex_colors", None)
    vc = np.asarray(vc)[:, :3] if vc is not None and len(vc) == len(mesh.vertices) else None
    baked = None
    with _failure_recorded(rep["closed"], "texture_error"):
        at, image = bake(
            mesh,
            scene,
            texture_size=size or DEFAULT_TEXTURE_SIZE,
            vertex_colours=vc,
            progress=progress.sub(0.0, 0.9) if progress is not None else None,
        )
        files = export_textured(folder / f"closed.{fmt}", mesh, atlas_=at, texture=image, up=up, scene=scene)
        baked = (at, image)
        rep["closed"]["texture"] = [f.name for f in files]
        if fmt == "glb":
            _record_frame(rep, scene, up)
    rep["timings_s"]["texture"] = round(time.perf_counter() - t0, 4)
    return baked


@contextmanager
def _failure_recorded(record: dict, key: str):
    """An optional output (the texture, the USD stage): its error becomes ``record[key]`` and the other
    files are still written.  A cancel is raised, and so is an OSError that says the output itself
    cannot be written (a full disk, ...): export_results reports that one."""
    import errno

    try:
        yield
    except Cancelled:
        raise
    except OSError as e:
        if e.errno in {getattr(errno, n, None) for n in ("ENOSPC", "EDQUOT", "EROFS", "EIO", "EFBIG", "EACCES")}:
            raise
        record[key] = f"{type(e).__name__}: {e}"
    except Exception as e:
        record[key] = f"{type(e).__name__}: {e}"


def _record_frame(rep: dict, scene, up: str) -> None:
    """``report["output_frame"]``: the rotation the .glb and the USD stage carry at their root."""
    from sketchfit.geometry.upaxis import output_frame

    rep["output_frame"] = output_frame([v.R for v in getattr(scene, "views", None) or []], up).describe()


def _export_usd(folder: Path, scene, results, mesh, baked, up: str, rep: dict) -> None:
    """``scene.usdc`` (and its texture) into ``folder``; records the files (or the error) and time in ``rep``.

    metersPerUnit 1.0: COLMAP and VisualSFM models carry no unit (``report["units"]``)."""
    from sketchfit.closure.usd import export_usd

    t0 = time.perf_counter()
    with _failure_recorded(rep, "usd_error"):
        files = export_usd(folder / "scene.usdc", scene, results, mesh, up=up, meters_per_unit=1.0, texture=baked)
        rep["usd"] = {"files": [f.name for f in files], "up_axis": up.upper(), "meters_per_unit": 1.0}
        _record_frame(rep, scene, up)
    rep["timings_s"]["usd"] = round(time.perf_counter() - t0, 4)


@dataclass
class FitRun:
    """Everything ``sketchfit fit`` produced."""

    results: list
    closed: ClosureResult | None = None
    report: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)


def load_inputs(scene_path, session_path, cloud=None):
    """Load and cross-check a scene (with another ``cloud`` file: ``--cloud``) and a session; raises
    InputError naming the file and field."""
    from sketchfit.scene import load_scene
    from sketchfit.session import load_session, validate_against_images

    scene = load_scene(scene_path, cloud=cloud)
    session = load_session(session_path)
    sizes = {v.name: (int(v.camera.width), int(v.camera.height)) for v in scene.views}
    validate_against_images(session, scene.image_names, session_path, sizes=sizes)
    for i, p in enumerate(session.primitives):
        for g in p.groups:
            if not session.strokes_of_group(g):
                raise InputError(session_path, f"group {g} has no strokes", f"primitives[{i}].groups")
    # Before any work: a truncated or corrupt photo would otherwise fail only in the colouring,
    # after the closure (or never, with --no-close).  JPEGs decode at 1/8 scale: ~1-5 ms a photo.
    from sketchfit.scene.scene import check_photos

    check_photos(scene, decode=True)
    return scene, session


def run_session(
    scene, session, *, close: bool = True, depth: int | None = None, progress: Progress | None = None, threads: int = 1
) -> FitRun:
    """Select, fit and (optionally) close every primitive of a session."""
    timings = {"select": 0.0, "fit": 0.0}
    results: list[FitResult] = []
    selections: dict = {}
    n = max(len(session.primitives), 1)
    fit_share = 0.5 if close else 1.0
    for i in range(len(session.primitives)):
        report(progress, fit_share * i / n, f"primitive {i + 1}/{n}: selecting")
        t0 = time.perf_counter()
        for g in session.primitives[i].groups:
            if g not in selections and session.strokes_of_group(g):
                selections[g] = select_for_group(scene, session, g)
        t1 = time.perf_counter()
        results.append(fit_primitive(scene, session, i, selections=selections))
        t2 = time.perf_counter()
        timings["select"] += t1 - t0
        timings["fit"] += t2 - t1
    closed = None
    if close:
        t0 = time.perf_counter()
        sub = progress.sub(fit_share, 1.0) if progress is not None else None
        if any(r and r.mesh is not None for r in results):
            closed = close_results(scene, results, depth=depth, progress=sub, threads=threads)
        timings["close"] = time.perf_counter() - t0
    return FitRun(results, closed, timings=timings)


# ---------------------------------------------------------------------------------------------
# Command-line entry points (sketchfit.cli wires these)
def fit_settings(args) -> dict:
    """report.json's ``settings`` from ``fit``'s options (:data:`FIT_SETTINGS`; the texture's are
    added by :func:`export_results`): ``depth`` is the one used (the default filled in), null
    with ``no_close``."""
    from sketchfit.closure.defaults import DEFAULT_DEPTH

    out = {k: getattr(args, k) for k in FIT_SETTINGS if hasattr(args, k)}
    out["no_close"] = bool(getattr(args, "no_close", False))
    out["depth"] = None if out["no_close"] else (DEFAULT_DEPTH if args.depth is None else int(args.depth))
    return out


def run_fit(args) -> int:
    """``sketchfit fit``: the output folder is checked and locked before any work (InputError: exit 2),
    written into a temporary folder beside it, and swapped in whole at the end (:mod:`sketchfit.io.outdir`)."""
    from sketchfit.io.outdir import OutputDir, watch
    from sketchfit.progress import TqdmProgress, detail

    # argparse checks these (sketchfit.cli.DEPTH_RANGE, TEXTURE_SIZE_RANGE: the same figures; the core
    # may not import the cli); again here for callers that build ``args`` themselves (a depth below 1
    # crashes the Poisson solver's octree).
    for opt, value, (lo, hi) in (
        ("--depth", args.depth, (1, 12)),
        ("--texture-size", getattr(args, "texture_size", None), (64, 16384)),
    ):
        if value is not None and not (isinstance(value, int) and lo <= value <= hi):
            raise InputError(None, f"must be an integer from {lo} to {hi}, got {value!r}", opt)
    out = OutputDir(args.out, replace=True, inputs=[args.scene, args.session, getattr(args, "cloud", None)])
    with out:  # before any work: a file in the way, a read-only or full disk, another run's lock
        t0 = time.perf_counter()
        scene, session = load_inputs(args.scene, args.session, cloud=getattr(args, "cloud", None))
        t_load = time.perf_counter() - t0
        prog = TqdmProgress("fit", disable=True if getattr(args, "quiet", False) else None)
        watch(prog)  # SIGTERM / SIGINT cancel it (sketchfit.cli)
        try:
            # Headless: the solver may have every core.
            run = run_session(
                scene, session, close=not args.no_close, depth=args.depth, progress=prog, threads=os.cpu_count() or 1
            )
        finally:
            prog.close()
        timings = {"load": t_load, **run.timings}
        texture = getattr(args, "texture", None)
        prog = TqdmProgress("texture", disable=True if getattr(args, "quiet", False) or not texture else None)
        watch(prog)
        try:
            rep = export_results(
                out,
                session,
                run.results,
                run.closed,
                timings,
                scene=scene,
                texture=texture,
                texture_size=getattr(args, "texture_size", None),
                progress=prog,
                inputs={"scene": args.scene, "session": args.session},
                settings=fit_settings(args),
                usd=bool(getattr(args, "usd", False)),
                up=getattr(args, "up", None) or "y",
            )
        finally:
            prog.close()
    if getattr(args, "json", False):  # report.json's bytes; stdout holds nothing else
        sys.stdout.write(report_json(rep))
        sys.stdout.flush()
    detail("timings: " + ", ".join(f"{k} {v:.2f} s" for k, v in rep["timings_s"].items()))
    failed = [(i, r) for i, r in enumerate(run.results) if not r]
    for i, r in enumerate(run.results):
        if r and not getattr(args, "quiet", False):
            print(f"  {i:03d} {r.kind:<11} {r.n_points:>7} points  rms {r.rms:.4g}", file=sys.stderr)
    if run.closed is not None and not run.closed:
        print(f"sketchfit: closure failed: {run.closed.reason}", file=sys.stderr)
    if failed:
        i, r = failed[0]
        more = f" (and {len(failed) - 1} more; see report.json)" if len(failed) > 1 else ""
        print(f"sketchfit: error: {args.session}: {r.reason}{more}", file=sys.stderr)
        # FORMATS.md knows 0 and 2: a primitive that cannot be fitted from the strokes given is bad input.
        return 2
    if run.closed is not None and not run.closed:
        return 2
    if rep.get("closed", {}).get("texture_error"):
        print(
            f"sketchfit: error: texture: {rep['closed']['texture_error']} (everything else was written)",
            file=sys.stderr,
        )
        return 2
    if rep.get("usd_error"):
        print(f"sketchfit: error: usd: {rep['usd_error']} (everything else was written)", file=sys.stderr)
        return 2
    if getattr(args, "quiet", False):
        return 0
    print(
        f"wrote {args.out} ({len(run.results)} primitives"
        f"{', closed mesh ' + str(rep['closed']['faces']) + ' faces' if 'closed' in rep and rep['closed'].get('faces') else ''})",
        file=sys.stderr,
    )
    return 0


def run_select(args) -> int:
    from sketchfit.scene.loader import given_cloud
    from sketchfit.selection.cli import run_select as _run

    cloud = getattr(args, "cloud", None)
    _not_over_cloud(cloud, args.out)
    with given_cloud(args.scene, cloud):  # --cloud FILE: the scene loaded inside reads it
        return _run(args)


def run_baseline(args) -> int:
    from sketchfit.closure.baseline import run_baseline_cli
    from sketchfit.scene.loader import given_cloud

    cloud = getattr(args, "cloud", None)
    _not_over_cloud(cloud, Path(args.out) / "poisson.ply")
    with given_cloud(args.scene, cloud):
        return run_baseline_cli(args)


def _not_over_cloud(cloud, output) -> None:
    """Refuse an output that is the ``--cloud`` file itself (the output checks know only the scene's files)."""
    if cloud is not None and os.path.exists(cloud) and os.path.exists(output) and os.path.samefile(cloud, output):
        raise InputError(
            output, "is one of this run's inputs (the --cloud file): writing there would destroy it", "--out"
        )
