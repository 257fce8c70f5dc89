"""A real capture without ground truth: consistency of the fitted columns and their silhouettes.

    python benchmarks/realcapture.py                       # Herz-Jesu-P8 from ../shared/data
    python benchmarks/realcapture.py --work /tmp/hj --out /tmp/hj/overlays --resolution 768

The scene (default ``../shared/data/herzjesu-p8``: 8 real photos, benchmark cameras, a sparse
cloud) is densified once into ``--work`` (``sketchfit densify``; the photos and the model are
linked, never copied), then the session (default ``tests/data/herzjesu_columns_session.json``:
loose scribbles on photos 0001 and 0002 over the big column left of the left portal, the wall left
of it, and the right portal's three colonnettes) is fitted with the pipeline (no closure).

Printed, since a real scene has no ground-truth surface:

- each primitive's parameters and points;
- consistency: the spread of the radii of the columns of one design (the colonnettes:
  (max - min) / mean), the angles between their axes, the wall's normal against the columns' axes
  (orthogonal for a vertical column before a vertical wall);
- the silhouette score (``sketchfit.geometry.silhouette``) of every cylinder on every photo no
  stroke was drawn on: the median distance (px) from the projected contour lines to the strongest
  intensity edge within +-10 px, and the share within 2 px; the same for the radius scaled by
  0.9 and 1.1 (so that each figure can be read against what a 10 % error does on that photo).

``--out`` gets one overlay per unstroked photo: the photo with each cylinder's contours (thick,
its group colour) and its mesh's edges (thin).  Look at them; they are derived from the data
set's photos, so they stay out of the repository.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np

HERE = Path(__file__).resolve().parent
DEFAULT_SCENE = HERE.parents[1] / "shared" / "data" / "herzjesu-p8"
DEFAULT_SESSION = HERE.parent / "tests" / "data" / "herzjesu_columns_session.json"


def prepare(scene: Path, work: Path, resolution: int | None) -> tuple[Path, float | None]:
    """Link the scene's photos and model into ``work`` and densify there once; (root, seconds or None)."""
    from sketchfit.cli import main

    work.mkdir(parents=True, exist_ok=True)
    for sub in ("images", "sparse"):
        link = work / sub
        if not link.exists():
            link.symlink_to((scene / sub).resolve())
    if (work / "dense" / "fused.ply").exists():
        return work, None
    t0 = time.perf_counter()
    args = ["densify", str(work)] + (["--resolution", str(resolution)] if resolution else [])
    if main(args) != 0:
        raise SystemExit(f"densify failed in {work}")
    return work, time.perf_counter() - t0


def _hex_bgr(colour: str) -> tuple[int, int, int]:
    c = colour.lstrip("#")
    return int(c[4:6], 16), int(c[2:4], 16), int(c[0:2], 16)


def overlay(scene, view, fits, colours, path: Path) -> None:
    """The photo with each cylinder's contours and its mesh's edges drawn on it."""
    import cv2

    from sketchfit.geometry.silhouette import cylinder_contours

    img = cv2.imread(str(scene.image_path(view.name)), cv2.IMREAD_COLOR)
    for (_, res), col in zip(fits, colours):
        p = res.params
        if res.mesh is not None:
            edges = np.asarray(res.mesh.edges_unique)
            V = np.asarray(res.mesh.vertices)
            pr = view.project(V)
            for a, b in edges[:: max(1, len(edges) // 1500)]:
                if pr.in_image[a] and pr.in_image[b]:
                    pa, pb = pr.pixels[a] - 0.5, pr.pixels[b] - 0.5
                    cv2.line(img, tuple(int(round(x)) for x in pa), tuple(int(round(x)) for x in pb), col, 1)
        for seg in cylinder_contours(p["point"], p["axis"], p["radius"], p["extent"], view.center):
            pr = view.project(seg)
            if pr.in_front.all():
                a, b = (tuple(int(round(x)) for x in q - 0.5) for q in pr.pixels)
                cv2.line(img, a, b, col, 3)
    cv2.imwrite(str(path), img)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", type=Path, default=DEFAULT_SCENE)
    ap.add_argument("--session", type=Path, default=DEFAULT_SESSION)
    ap.add_argument("--work", type=Path, default=Path("/tmp/sketchfit-realcapture"))
    ap.add_argument("--resolution", type=int, default=None, help="densify's --resolution (default: its own)")
    ap.add_argument("--out", type=Path, default=None, help="folder for the overlay images")
    args = ap.parse_args(argv)
    if not (args.scene / "images").is_dir():
        print(f"no scene at {args.scene} (the ../shared data is absent): nothing to measure")
        return 0

    import cv2

    from sketchfit.geometry.silhouette import cylinder_contours, image_gradients, silhouette_alignment
    from sketchfit.pipeline import fit_primitive, load_inputs

    root, dense_s = prepare(args.scene, args.work, args.resolution)
    scene, session = load_inputs(root, args.session)
    print(
        f"scene {args.scene.name}: {len(scene.points):,} points "
        f"(densified {f'now in {dense_s:.0f} s' if dense_s else 'before'}), {len(scene.views)} photos"
    )
    colour_of = {gid: g.color for gid, g in session.groups.items()}
    name_of = {gid: g.name for gid, g in session.groups.items()}
    fits = []
    t0 = time.perf_counter()
    for i, prim in enumerate(session.primitives):
        res = fit_primitive(scene, session, i)
        g = prim.groups[0]
        label = name_of.get(g, f"group {g}")
        if not res:
            print(f"  #{i} {prim.kind:9s} {label:22s} FAILED: {res.reason}")
            continue
        p = res.params
        if prim.kind == "cylinder":
            print(
                f"  #{i} cylinder  {label:22s} radius {p['radius']:.4f} m  length {p['extent'][1] - p['extent'][0]:.2f} m"
                f"  axis {np.array2string(np.asarray(p['axis']), precision=3)}  n {res.n_points:6d}  rms {res.rms:.4f} m"
            )
        else:
            print(f"  #{i} {prim.kind:9s} {label:22s} n {res.n_points:6d}  rms {res.rms:.4f} m")
        fits.append((i, prim, res))
    print(f"fit: {time.perf_counter() - t0:.1f} s")

    cyl = [(i, r) for i, prim, r in fits if prim.kind == "cylinder"]
    design = [
        (i, r) for i, prim, r in fits if prim.kind == "cylinder" and "colonnette" in name_of.get(prim.groups[0], "")
    ]
    if len(design) >= 2:
        radii = np.array([r.params["radius"] for _, r in design])
        axes = [np.asarray(r.params["axis"]) for _, r in design]
        ang = [np.degrees(np.arccos(min(1.0, abs(a @ b)))) for k, a in enumerate(axes) for b in axes[k + 1 :]]
        print(
            f"columns of one design ({len(design)}): radii {np.array2string(radii, precision=4)} m, spread "
            f"(max - min) / mean {100 * np.ptp(radii) / radii.mean():.1f} %, axes {min(ang):.2f}-{max(ang):.2f} deg apart"
        )
    walls = [r for _, prim, r in fits if prim.kind == "plane"]
    for w in walls:
        n = np.asarray(w.params["normal"])
        angs = [90.0 - np.degrees(np.arccos(min(1.0, abs(n @ np.asarray(r.params["axis"]))))) for _, r in cyl]
        print(f"wall normal against the columns' axes: off orthogonal by {', '.join(f'{a:.2f}' for a in angs)} deg")

    stroked = {s.image for s in session.strokes}
    free = [v for v in scene.views if v.name not in stroked]
    print(
        f"\nsilhouette score on the {len(free)} photos without strokes (median px to the edge, share within 2 px; radius x0.9 / x1.1)"
    )
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
    for v in free:
        gray = cv2.imread(str(scene.image_path(v.name)), cv2.IMREAD_GRAYSCALE)
        grads = image_gradients(gray)
        cells = []
        for i, r in cyl:
            p = r.params
            row = []
            for k in (1.0, 0.9, 1.1):
                c = cylinder_contours(p["point"], p["axis"], k * p["radius"], p["extent"], v.center)
                row.append(silhouette_alignment(grads, v, c))
            if row[0]["n"] == 0:
                cells.append(f"#{i} -")
                continue
            cells.append(
                f"#{i} {row[0]['median_px']:.1f} px {100 * row[0]['within_2px']:.0f} % "
                f"({row[1]['median_px']:.1f} / {row[2]['median_px']:.1f}) n {row[0]['n']}"
            )
        print(f"  {v.name}: " + "; ".join(cells))
        if args.out:
            cols = [_hex_bgr(colour_of.get(session.primitives[i].groups[0], "#FF0000")) for i, _ in cyl]
            overlay(scene, v, cyl, cols, args.out / f"overlay_{Path(v.name).stem}.png")
    if args.out:
        print(f"overlays in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
