"""Point selection: quality on the synthetic scenes, and speed of the fast path.

    python3 benchmarks/bench_selection.py [--quick] [--quality-only | --speed-only] [--scenes DIR]

Quality: for every synthetic scene (sketchfit.synth, written to a temporary
folder or read from ``--scenes DIR/NAME``) and every stroke group of its
session (the simulated user's strokes), the paper's plain tube formula
(``mode="tube", visibility=False``) beside ours (``mode="region"`` with
``kind=`` the primitive's kind, i.e. the surface-aware refinement, for
whole-surface groups; ``"tube"`` with visibility and view agreement for
curve groups).  Precision = share of selected points whose truth label is
the group's primitive; recall = share of that primitive's cloud points
selected (every point of the surface, seen or not).  Curve groups mark an
edge, not a surface: their recall against the whole surface has no target;
instead ``Pe`` (share of selected points of the surface within 2 % of the
scene diagonal of the true edge curve) and ``cov`` (share of the true
curve's length with a selected point that close) are printed; the target
is precision >= the paper's.

Speed: a random cloud on a few surfaces seen by 3 cameras, strokes with
2,000 samples in total; the direct formula is timed on a subsample and
scaled linearly (it is O(N K)).  Peak extra memory by tracemalloc.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from sketchfit.kinds import WHOLE_SURFACE_KINDS, refine_args
from sketchfit.selection import SelectionContext, log_mixture_direct, select_group
from sketchfit.selection.strokes import stroke_gaussians

WHOLE = set(WHOLE_SURFACE_KINDS)


def load_strokes(session_path):
    """Strokes of a session file (sketchfit.session.load_session when it exists)."""
    from sketchfit.selection.cli import read_strokes

    return read_strokes(session_path)


def group_table(scene_dir: Path):
    from sketchfit.scene import load_scene

    scene = load_scene(scene_dir)
    labels = np.load(scene_dir / "truth" / "labels.npy")
    truth = json.loads((scene_dir / "truth" / "truth.json").read_text())
    strokes, kinds = load_strokes(scene_dir / "session.json")
    label_of = {}
    for p in truth["primitives"]:
        for g in p.get("groups") or [p.get("group")]:
            label_of[int(g)] = int(p["label"])
    curves = {}
    for p in truth["primitives"]:
        if "curves" in p.get("params", {}):
            for g, c in zip(p["groups"], p["params"]["curves"]):
                curves[int(g)] = _resample_curve(np.asarray(c, float))
    tol = 0.02 * float(truth["diagonal"])
    ctx = SelectionContext(scene)
    rows = []
    for g in sorted({s.group for s in strokes}):
        sts = [s for s in strokes if s.group == g]
        kind = kinds.get(g, "?")
        lab = label_of.get(g)
        n_true = int((labels == lab).sum())
        res = {}
        ours = dict(mode="region", **refine_args(kind)) if kind in WHOLE else dict(mode="tube")
        for name, kw in (("paper", dict(mode="tube", visibility=False)), ("ours", dict(visibility=True, **ours))):
            t = time.perf_counter()
            r = select_group(ctx, sts, estimate_normals=False, **kw)
            dt = time.perf_counter() - t
            sel = labels[r.mask]
            prec = float((sel == lab).mean()) if len(sel) else 0.0
            rec = float((sel == lab).sum() / max(1, n_true))
            edge = None
            if g in curves and len(sel):
                from scipy.spatial import cKDTree

                pts = scene.points[r.mask]
                dd, _ = cKDTree(curves[g]).query(pts)
                dc, _ = cKDTree(pts).query(curves[g])
                edge = (float(((dd < tol) & (sel == lab)).mean()), float((dc < tol).mean()))
            res[name] = (prec, rec, int(r.mask.sum()), dt, edge, r.timings.get("refine"))
        rows.append((scene_dir.name, g, kind, len({s.image for s in sts}), res))
    return rows


def _resample_curve(c, n=400):
    seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    at = np.linspace(0.0, cum[-1], n)
    return np.stack([np.interp(at, cum, c[:, k]) for k in range(3)], axis=1)


def quality(args):
    from sketchfit.synth import SCENES, make_scene

    base = Path(args.scenes) if args.scenes else Path(tempfile.mkdtemp(prefix="sketchfit-bench-sel-"))
    print("\n== quality on the synthetic scenes (simulated user's strokes) ==")
    print(
        f"{'scene':9s} {'grp':>3s} {'kind':11s} {'views':>5s} | {'paper P':>7s} {'R':>6s} {'n':>7s} {'s':>6s} | "
        f"{'ours P':>7s} {'R':>6s} {'n':>7s} {'s':>6s} {'refine':>6s} | targets; curves: paper / ours Pe, cov"
    )
    fails = 0
    names = list(SCENES)[:2] if args.quick else list(SCENES)
    for nm in names:
        d = base / nm
        if not (d / "truth" / "labels.npy").is_file():
            make_scene(nm, d, seed=0, scale=0.5 if args.quick else 1.0)
        for scene, g, kind, nv, res in group_table(d):
            pp, pr, pn, pdt, pedge, _ = res["paper"]
            op, orc, on, odt, oedge, oref = res["ours"]
            tgt = []
            if kind in WHOLE:
                tgt.append("P>=0.95 " + ("ok" if op >= 0.95 else "MISS"))
                fails += op < 0.95
                if nv >= 2:
                    tgt.append("R>=0.6 " + ("ok" if orc >= 0.6 else "MISS"))
                    fails += orc < 0.6
            else:
                tgt.append("P>=paper " + ("ok" if op >= pp else "MISS"))
                fails += op < pp
                if pedge and oedge:
                    tgt.append(f"Pe {pedge[0]:.2f}/{oedge[0]:.2f} cov {pedge[1]:.2f}/{oedge[1]:.2f}")
            ref = f"{oref:6.2f}" if oref is not None else "     -"
            print(
                f"{scene:9s} {g:3d} {kind:11s} {nv:5d} | {pp:7.3f} {pr:6.3f} {pn:7d} {pdt:6.2f} | "
                f"{op:7.3f} {orc:6.3f} {on:7d} {odt:6.2f} {ref} | {', '.join(tgt)}",
                flush=True,
            )
    print(
        f"targets missed: {fails}  (times in s on this machine; 'refine' is the part of 'ours' spent "
        f"in the surface refinement; the paper's tube is the reference)"
    )


class _S:
    def __init__(self, image, group, width, points, pressure=None):
        self.image, self.group, self.width = image, group, width
        self.points, self.pressure = np.asarray(points, float), pressure


def speed_scene(n_points, seed=0):
    """A cloud on a box-and-cylinder scene with 3 cameras (Scene objects built in memory)."""
    from sketchfit.geometry import look_at
    from sketchfit.scene.camera import Camera, View
    from sketchfit.scene.scene import Scene

    rng = np.random.default_rng(seed)
    # ground plane + a cylinder + a wall, points uniform on each.
    n1, n2 = n_points // 2, n_points // 4
    n3 = n_points - n1 - n2
    ground = np.c_[rng.uniform(-3, 3, (n1, 2)), rng.normal(0, 0.003, n1)]
    th = rng.uniform(0, 2 * np.pi, n2)
    z = rng.uniform(0, 1.5, n2)
    cyl = np.c_[0.4 * np.cos(th), 0.4 * np.sin(th), z]
    wall = np.c_[rng.uniform(-3, 3, n3), np.full(n3, 2.0) + rng.normal(0, 0.003, n3), rng.uniform(0, 2.5, n3)]
    pts = np.concatenate([ground, cyl, wall])
    views = []
    for k, ang in enumerate((-0.5, 0.0, 0.5)):
        c = np.array([5 * np.sin(ang), -5 * np.cos(ang), 1.6])
        R, t = look_at(c, (0, 0, 0.7))
        views.append(View(f"{k:03d}.jpg", Camera("PINHOLE", 1600, 1200, [1400, 1400, 800, 600]), R, t))
    scene = Scene(Path("."), views, pts, np.full((len(pts), 3), 128, np.uint8))
    # Strokes: zig-zags over the cylinder in each view, ~2,000 samples in all (sigma = 8 px): the
    # zig-zag's frequency is the smallest (in quarter periods) that reaches 2,000 samples.
    for f in np.arange(12.0, 40.0, 0.5):
        strokes = []
        for v in views:
            tt = np.linspace(0, 1, 800)
            p3 = np.c_[0.25 * np.sin(f * np.pi * tt), -0.45 * np.ones_like(tt), 0.2 + 1.1 * tt]
            strokes.append(_S(v.name, 0, 8.0, v.project(p3).pixels))
        if sum(len(stroke_gaussians([s])[0]) for s in strokes) >= 2000:
            break
    return scene, strokes


def speed(args):
    print("\n== speed ==")
    n = 200_000 if args.quick else 1_000_000
    scene, strokes = speed_scene(n)
    # Scale the stroke spacing so the three views hold 2,000 samples in total.
    K = sum(len(stroke_gaussians([s])[0]) for s in strokes)
    print(f"cloud {n} points, 3 marked views, {K} stroke samples (sigma 8 px)")
    ctx = SelectionContext(scene)
    t = time.perf_counter()
    for s in strokes:
        ctx.view_data(s.image, True)
    t_cold = time.perf_counter() - t
    gauss = {s.image: stroke_gaussians([s]) for s in strokes}
    reps, cpus, reps1 = [], [], []
    for _ in range(3 if args.quick else 7):
        ctx._mix.clear()  # a new stroke on every view: every view's mixture is recomputed
        ctx._exact.clear()
        t, c = time.perf_counter(), time.process_time()
        r = select_group(ctx, strokes, estimate_normals=False)
        reps.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
        # The GUI's case: a new stroke on one view (the others' mixtures are cached).
        strokes[0].points = strokes[0].points + 0.25
        t = time.perf_counter()
        select_group(ctx, strokes, estimate_normals=False)
        reps1.append(time.perf_counter() - t)
    fast = float(np.median(reps))
    # The direct formula on a subsample, scaled linearly.
    # (Timed on the points each view sees, as select_group's direct method evaluates them.)
    m = 20_000
    t, c = time.perf_counter(), time.process_time()
    n_eval = 0
    for s in strokes:
        vd = ctx.view_data(s.image, True)
        mu, sig = gauss[s.image]
        sub = np.random.default_rng(1).choice(len(vd.seen_idx), min(m, len(vd.seen_idx)), replace=False)
        log_mixture_direct(vd.seen_pix[sub].astype(np.float64), mu, sig)
        n_eval += len(vd.seen_idx) / len(sub)
    direct = (time.perf_counter() - t) * (n_eval / len(strokes))
    direct_cpu = (time.process_time() - c) * (n_eval / len(strokes))
    fast_cpu = float(np.median(cpus))
    print(f"projection + depth buffers (once per view, cached): {t_cold * 1e3:8.1f} ms")
    print(
        f"select_group fast, warm context, all 3 views' mixtures new (median of {len(reps)}): "
        f"{fast * 1e3:8.1f} ms wall, {fast_cpu * 1e3:8.1f} ms CPU ({r.n_selected} selected, "
        f"{ {k: round(v * 1e3, 1) for k, v in r.timings.items()} } ms)"
    )
    print(
        f"select_group fast, warm context, one view's mixture new (the GUI, median): "
        f"{float(np.median(reps1)) * 1e3:8.1f} ms wall"
    )
    print(
        f"direct formula (timed on {m} points, scaled to {n}): {direct * 1e3:8.0f} ms wall, "
        f"{direct_cpu * 1e3:8.0f} ms CPU"
    )
    print(
        f"ratio direct / fast: {direct / fast:8.0f}x wall, {direct_cpu / fast_cpu:8.0f}x CPU   "
        f"(target >= 100x, fast <= 100 ms)"
    )
    # Exactness of this run.
    rd = select_group(ctx, strokes, method="direct", estimate_normals=False) if args.quick else None
    if rd is not None:
        agree = float((rd.mask == r.mask).mean())
        print(f"mask agreement fast vs direct: {agree:.6f}")

    n10 = 1_000_000 if args.quick else 10_000_000
    scene, strokes = speed_scene(n10, seed=2)
    cloud_bytes = scene.points.nbytes + scene.colors.nbytes
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    t = time.perf_counter()
    r = select_group(scene, strokes, estimate_normals=False)
    cold = time.perf_counter() - t
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    ctx = SelectionContext(scene)
    for s in strokes:
        ctx.view_data(s.image, True)
    t = time.perf_counter()
    r2 = select_group(ctx, strokes, estimate_normals=False)
    warm = time.perf_counter() - t
    print(
        f"{n10} points: cold select (projection, depth buffers, mixture, threshold) {cold:6.2f} s, "
        f"warm {warm:6.2f} s; peak extra memory {peak / 2**20:7.1f} MiB = "
        f"{peak / cloud_bytes:4.2f} x the cloud ({cloud_bytes / 2**20:.0f} MiB); {r2.n_selected} selected"
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--quality-only", action="store_true")
    ap.add_argument("--speed-only", action="store_true")
    ap.add_argument("--scenes", default=None, help="folder with (or for) the synthetic scenes")
    args = ap.parse_args()
    if not args.speed_only:
        quality(args)
    if not args.quality_only:
        speed(args)


if __name__ == "__main__":
    main()
