"""``sketchfit select SCENE SESSION.json --group N --out POINTS.ply [--json] [--mode auto|tube|region]``.

The lead's ``sketchfit.pipeline.run_select`` calls :func:`run_select`.  The
session is read with :func:`sketchfit.session.load_session` (the full
validator); ``--mode auto`` is :func:`sketchfit.kinds.selection_mode`, the
rule ``sketchfit fit`` and the GUI use.
"""

from __future__ import annotations

import json
import sys
import time

from sketchfit.errors import InputError
from sketchfit.kinds import refine_args, refine_kind, selection_mode


def read_strokes(path) -> tuple[list, dict]:
    """The session's strokes and, per group id, the kind of the first primitive using it."""
    strokes, kinds = _read(path)
    return strokes, {g: ks[0] for g, ks in kinds.items()}


def _read(path) -> tuple[list, dict[int, list[str]]]:
    """The session's strokes and, per group id, the kinds of every primitive using it (in order)."""
    from sketchfit.session import load_session

    s = load_session(path)
    kinds: dict[int, list[str]] = {}
    for p in s.primitives:
        for g in p.groups:
            kinds.setdefault(int(g), []).append(p.kind)
    return list(s.strokes), kinds


def photo_sizes(scene) -> dict[str, tuple[int, int]]:
    """Image name -> (width, height) from the cameras (the photos on disk are checked against them)."""
    return {v.name: (int(v.camera.width), int(v.camera.height)) for v in scene.views}


def run_select(args) -> int:
    """The ``select`` command.  ``args``: scene, session, group, out, json, mode (auto)."""
    from sketchfit.io.outdir import OutputFile

    # Before any work: --out is a folder, its parent a file, a read-only or full disk, another run's lock.
    out = OutputFile(args.out, inputs=[args.scene, args.session])
    with out:  # open: checked and locked before any work; committed (moved into place) at the end
        code = _run_select(args, out)
    return code


def _run_select(args, out) -> int:
    from sketchfit.io.ply import write_ply
    from sketchfit.scene import load_scene
    from sketchfit.selection.select import select_group

    scene = load_scene(args.scene)
    strokes, kinds_of = _read(args.session)
    group = int(args.group)
    idx_all = [i for i, s in enumerate(strokes) if s.group == group]
    if not idx_all:
        raise InputError(args.session, f"group {group} has no strokes", "strokes[].group")
    for i in idx_all:
        if not scene.has_image(strokes[i].image):
            raise InputError(
                args.session, f"the scene {args.scene} has no image named {strokes[i].image!r}", f"strokes[{i}].image"
            )
    from sketchfit.session import Session, validate_against_images

    validate_against_images(Session(strokes), scene.image_names, args.session, sizes=photo_sizes(scene))
    kinds = kinds_of.get(group, [])
    mode = getattr(args, "mode", "auto") or "auto"
    if mode == "auto":
        mode = selection_mode(kinds)
    t = time.perf_counter()
    try:
        # (the refinement is given the kind's fitter, distance and region of interest)
        res = select_group(
            scene, [strokes[i] for i in idx_all], mode=mode, estimate_normals=False, **refine_args(refine_kind(kinds))
        )
    except InputError as e:
        raise InputError(args.session, e.message, e.field) from None
    select_s = time.perf_counter() - t
    if not res:
        raise InputError(args.session, f"group {group} selects no point ({res.reason})", "strokes[].points")
    from sketchfit.selection.select import SelectionContext, _selection_normals

    ctx = SelectionContext(scene)
    states = {nm: ctx.states(nm) for nm in res.views}
    normals = _selection_normals(ctx, res.indices, res.views, states)
    pts = scene.points[res.indices]
    try:
        write_ply(out.path, pts, normals=normals, colors=scene.colors[res.indices])
    except OSError as e:  # ENOSPC, EIO, a quota...: one line naming the output
        raise InputError(args.out, f"cannot write it: {e.strerror or e}; nothing was changed there", "--out") from None
    if getattr(args, "json", False):
        print(
            json.dumps(
                {"n_points": int(len(scene.points)), "n_selected": int(res.n_selected), "select_s": round(select_s, 4)}
            )
        )
    else:
        print(
            f"selected {res.n_selected} of {len(scene.points)} points ({mode}) in {select_s:.3f} s -> {args.out}",
            file=sys.stderr,
        )
    return 0
