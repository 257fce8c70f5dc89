"""GUI responsiveness: opening the example, pen-lift-to-highlight and drawing frame times.

Run under an X server (VTK needs one)::

    xvfb-run -a -s "-screen 0 1280x1024x24" python3 benchmarks/bench_gui.py [--quick]

Figures (absolute, on this machine, plus a ratio against a reference measured
in the same run):

- open: MainWindow construction + loading the bundled example until the
  window shows it, against ``load_scene`` alone (the GUI's overhead);
- pen lift -> highlight shown on a big cloud (1M points; --quick 200k):
  from the mouse release to the highlight rendered in the 3D view, against
  one full render of the cloud;
- frame time while the pen moves: one synthetic mouse move plus the repaint
  it causes, against the same full 3D render (the canvas must never wait on it).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("QT_API", "pyside6")

import numpy as np


def example_scene(tmp: Path, quick: bool) -> Path:
    from sketchfit.gui.app import example_dir

    ex = example_dir()
    if (ex / "sparse").exists() or list(ex.glob("*.nvm")):
        return ex
    from sketchfit.synth import make_scene

    print("(the bundled example is missing: using a synthetic postbox)", file=sys.stderr)
    return make_scene("postbox", tmp / "postbox", seed=0, scale=0.5 if quick else 1.0, n_views=8 if quick else 12)


def wait(app, cond, timeout=300.0):
    t0 = time.perf_counter()
    while not cond():
        app.processEvents()
        time.sleep(0.001)
        if time.perf_counter() - t0 > timeout:
            raise TimeoutError("timed out")


def big_scene(scene, n: int, seed: int = 0):
    """The scene's cloud resampled to ``n`` points (jittered copies: the same surfaces, denser)."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(scene.points), n)
    spacing = 0.002 * scene.diagonal
    pts = scene.points[idx] + rng.normal(0, spacing, (n, 3))
    normals = scene.normals[idx] if scene.normals is not None else None
    return scene.with_cloud(pts, scene.colors[idx], normals)


def body_stroke(view, radius=0.25, height=(0.2, 0.85), extent=1.05, rows=6):
    """A zig-zag over the synthetic post box's body as seen from ``view`` (pixels)."""
    c = view.center
    u = np.array([c[0], c[1], 0.0])
    u /= np.linalg.norm(u)
    v = np.cross([0, 0, 1.0], u)
    pts = []
    for k, f in enumerate(np.linspace(*height, rows)):
        a = np.radians(np.linspace(-35, 35, 14))
        a = a if k % 2 == 0 else a[::-1]
        for t in a:
            pts.append(f * extent * np.array([0, 0, 1.0]) + radius * (np.cos(t) * u + np.sin(t) * v))
    return view.project(np.array(pts)).pixels


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smaller cloud, fewer repetitions")
    ap.add_argument("--points", type=int, default=None, help="points of the big cloud (default 1M)")
    args = ap.parse_args()
    if not os.environ.get("DISPLAY"):
        print("bench_gui: needs an X server; run under xvfb-run", file=sys.stderr)
        return 2
    n_big = args.points or (200_000 if args.quick else 1_000_000)
    reps = 2 if args.quick else 4

    from PySide6.QtCore import QEvent, QPointF, QSettings, Qt
    from PySide6.QtGui import QMouseEvent
    from PySide6.QtWidgets import QApplication

    tmp = Path(tempfile.mkdtemp(prefix="bench_gui_"))
    os.environ["XDG_CACHE_HOME"] = str(tmp / "cache")
    app = QApplication.instance() or QApplication(sys.argv[:1])
    from sketchfit.gui.main_window import MainWindow
    from sketchfit.scene import load_scene

    src = example_scene(tmp, args.quick)
    scene_dir = tmp / "scene"
    shutil.copytree(src, scene_dir)
    session = scene_dir / "session.json"

    # -- reference: loading the scene alone (warm file cache)
    t0 = time.perf_counter()
    scene = load_scene(scene_dir)
    t_load = time.perf_counter() - t0

    # -- open the window on the example
    t0 = time.perf_counter()
    w = MainWindow(settings=QSettings(str(tmp / "b.ini"), QSettings.Format.IniFormat), confirm_close=False)
    w.resize(1260, 820)
    w.show()
    loaded = []
    w.scene_loaded.connect(lambda: loaded.append(time.perf_counter()))
    w.open_scene(scene_dir, session if session.is_file() else None)
    wait(app, lambda: loaded)
    w.view3d.render_now()
    app.processEvents()
    t_open = time.perf_counter() - t0
    wait(app, lambda: not w.busy)

    # -- the big cloud
    big = big_scene(scene, n_big)
    w.install_scene(big, scene_dir)
    wait(app, lambda: not w.busy)
    renders = []
    for _ in range(3):
        t0 = time.perf_counter()
        w.view3d.render_now()
        renders.append(time.perf_counter() - t0)
    t_render = float(np.median(renders))
    lod = w.view3d
    t_lod = float("nan")
    if lod._lod_actor is not None:
        lod._set_interacting(True)
        rs = []
        for _ in range(3):
            t0 = time.perf_counter()
            lod.render_now()
            rs.append(time.perf_counter() - t0)
        lod._set_interacting(False)
        t_lod = float(np.median(rs))

    canvas = w.canvas

    def send(etype, p, button, buttons):
        e = QMouseEvent(
            etype, p, QPointF(canvas.mapToGlobal(p.toPoint())), button, buttons, Qt.KeyboardModifier.NoModifier
        )
        QApplication.sendEvent(canvas, e)

    latencies, frame_times, select_s, preview_lat = [], [], [], []
    view_ids = np.linspace(0, len(big.views) - 1, reps).round().astype(int)
    for k in view_ids:
        w.set_frame(int(k))
        wait(app, lambda: not w.busy)
        app.processEvents()
        pix = body_stroke(big.views[int(k)])
        # Densify to ~1 px steps on screen, as a real pen delivers.
        dense = []
        for a, b in zip(pix[:-1], pix[1:]):
            m = max(2, int(np.linalg.norm(b - a) * canvas.scale))
            dense.extend(a + (b - a) * t for t in np.linspace(0, 1, m, endpoint=False))
        pts = [canvas.widget_from_image(*p) for p in dense]
        left = Qt.MouseButton.LeftButton
        send(QEvent.Type.MouseButtonPress, pts[0], left, left)
        for p in pts[1:]:
            t0 = time.perf_counter()
            send(QEvent.Type.MouseMove, p, Qt.MouseButton.NoButton, left)
            app.processEvents()  # the repaint the move scheduled
            frame_times.append(time.perf_counter() - t0)
        shown, previews = [], []
        w.selection_shown.connect(shown.append)
        w.preview_shown.connect(previews.append)
        send(QEvent.Type.MouseButtonRelease, pts[-1], left, Qt.MouseButton.NoButton)
        wait(app, lambda shown=shown: shown)
        w.selection_shown.disconnect()
        w.preview_shown.disconnect()
        latencies.append(shown[0])
        preview_lat.append(previews[0] if previews else float("nan"))
        sel = w.workspace.selection
        select_s.append(sel.seconds)
        if os.environ.get("SKETCHFIT_BENCH_VERBOSE"):
            res = sel.cache.get(sel.key, (None, None, None))[2]
            print(
                "  selection timings (ms):",
                {k: round(v * 1e3) for k, v in getattr(res, "timings", {}).items()},
                f"job {select_s[-1] * 1e3:.0f} ms, shown {latencies[-1] * 1e3:.0f} ms, "
                f"preview {preview_lat[-1] * 1e3:.0f} ms",
                flush=True,
            )
        wait(app, lambda: not w.busy)

    ft = np.array(frame_times)
    rows = [
        ("open the example window", t_open, "load_scene alone", t_load),
        (f"full 3D render, {w.view3d.n_displayed:,} pts", t_render, "(reference)", t_render),
        ("3D render while moving (LOD)", t_lod, "full render", t_render),
        ("pen lift -> LOD preview shown (median)", float(np.nanmedian(preview_lat)), "full render", t_render),
        ("pen lift -> full selection (first)", latencies[0], "full render", t_render),
        ("pen lift -> full selection (median)", float(np.median(latencies)), "full render", t_render),
        ("  of which full selection (worker, median)", float(np.median(select_s)), "full render", t_render),
        (f"pen move frame, median of {len(ft)}", float(np.median(ft)), "full render", t_render),
        ("pen move frame, 95th percentile", float(np.percentile(ft, 95)), "full render", t_render),
    ]
    print(
        f"\nbench_gui  cloud {n_big:,} points, {len(big.views)} photos, "
        f"scene {src.name}{' (quick)' if args.quick else ''}"
    )
    print(f"{'figure':<38}{'time':>11}   {'ratio':>8}  reference")
    for name, t, ref_name, ref in rows:
        print(f"{name:<38}{t * 1000:>9.1f} ms {t / ref:>8.3f}  {ref_name} ({ref * 1000:.1f} ms)")
    print("targets: open < 5 s; highlight within ~100 ms of the pen lift; frames well under 16 ms")
    w.close()
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
