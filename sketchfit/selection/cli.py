"""``sketchfit select SCENE SESSION.json --group N --out POINTS.ply [--json] [--mode auto|tube|region]``.

The lead's ``sketchfit.pipeline.run_select`` calls :func:`run_select`.  The
session is read with :func:`sketchfit.session.load_session` (the full
validator); if that module is missing, a minimal parser of FORMATS.md
section 2 is used instead.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from sketchfit.errors import InputError

WHOLE_SURFACE_KINDS = ("ellipsoid", "cylinder", "plane")


class _Stroke:
    """Minimal stroke record (used only when sketchfit.session is unavailable)."""

    def __init__(self, image, group, width, points, pressure=None):
        self.image, self.group, self.width, self.points, self.pressure = image, group, width, points, pressure


def _minimal_read(path: Path):
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8-sig"))
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(path, f"cannot read the session: {e}") from None
    if not isinstance(data, dict) or not isinstance(data.get("strokes", []), list):
        raise InputError(path, "expected a sketchfit session object with a list of strokes", "strokes")
    strokes = []
    for i, s in enumerate(data.get("strokes", [])):
        try:
            pts = np.asarray(s["points"], dtype=np.float64)
            if pts.ndim != 2 or pts.shape[1] not in (2, 3) or len(pts) == 0:
                raise ValueError("shape")
            strokes.append(_Stroke(str(s["image"]), int(s["group"]), float(s["width"]), pts[:, :2],
                                   pts[:, 2] if pts.shape[1] == 3 else None))
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(path, f"malformed stroke ({e})", f"strokes[{i}]") from None
    kinds = {}
    for p in data.get("primitives", []):
        for g in p.get("groups", []):
            kinds.setdefault(int(g), p.get("kind"))
    return strokes, kinds


def read_strokes(path) -> tuple[list, dict]:
    """The session's strokes and, per group id, the kind of the first primitive using it."""
    try:
        from sketchfit.session import load_session
    except ImportError:
        return _minimal_read(Path(path))
    s = load_session(path)
    kinds = {}
    for p in s.primitives:
        for g in p.groups:
            kinds.setdefault(int(g), p.kind)
    return list(s.strokes), kinds


def auto_mode(kind: str | None) -> str:
    """Region for whole-surface kinds, tube for curve kinds (and groups no primitive uses)."""
    return "region" if kind in WHOLE_SURFACE_KINDS else "tube"


def run_select(args) -> int:
    """The ``select`` command.  ``args``: scene, session, group, out, json, mode (auto)."""
    from sketchfit.io.outdir import OutputFile

    # Before any work: --out is a folder, its parent a file, a read-only or full disk, another run's lock.
    out = OutputFile(args.out)
    with out:  # open: checked and locked before any work; committed (moved into place) at the end
        code = _run_select(args, out)
    return code


def _run_select(args, out) -> int:
    from sketchfit.io.ply import write_ply
    from sketchfit.scene import load_scene
    from sketchfit.selection.select import select_group

    scene = load_scene(args.scene)
    strokes, kinds = read_strokes(args.session)
    group = int(args.group)
    idx_all = [i for i, s in enumerate(strokes) if s.group == group]
    if not idx_all:
        raise InputError(args.session, f"group {group} has no strokes", "strokes[].group")
    for i in idx_all:
        if not scene.has_image(strokes[i].image):
            raise InputError(args.session, f"the scene {args.scene} has no image named {strokes[i].image!r}",
                             f"strokes[{i}].image")
    mode = getattr(args, "mode", "auto") or "auto"
    if mode == "auto":
        mode = auto_mode(kinds.get(group))
    t = time.perf_counter()
    try:
        kind = kinds.get(group)
        res = select_group(scene, [strokes[i] for i in idx_all], mode=mode, estimate_normals=False,
                           kind=kind if kind in WHOLE_SURFACE_KINDS else None)
    except InputError as e:
        raise InputError(args.session, e.message, e.field) from None
    select_s = time.perf_counter() - t
    if not res:
        raise InputError(args.session, f"group {group} selects no point ({res.reason})", "strokes[].points")
    from sketchfit.selection.select import _selection_normals
    from sketchfit.selection.select import SelectionContext

    ctx = SelectionContext(scene)
    states = {nm: ctx.states(nm) for nm in res.views}
    normals = _selection_normals(ctx, res.indices, res.views, states)
    pts = scene.points[res.indices]
    try:
        write_ply(out.path, pts, normals=normals, colors=scene.colors[res.indices])
    except OSError as e:  # ENOSPC, EIO, a quota...: one line naming the output
        raise InputError(args.out, f"cannot write it: {e.strerror or e}; nothing was changed there", "--out") from None
    if getattr(args, "json", False):
        print(json.dumps({"n_points": int(len(scene.points)), "n_selected": int(res.n_selected),
                          "select_s": round(select_s, 4)}))
    else:
        print(f"selected {res.n_selected} of {len(scene.points)} points ({mode}) in {select_s:.3f} s -> {args.out}",
              file=sys.stderr)
    return 0
