"""Benchmark of the texture export (issue 6, "Beyond"): atlas, bake and OBJ / GLB export.

On the bundled postbox example: its ground-truth primitives closed with
``close_primitives`` (depth 9, about 790k faces; ``--quick``: depth 7, about
47k faces), then

- ``atlas``: xatlas charts and packing (:func:`sketchfit.closure.texture.atlas`);
- ``rasterise``: the atlas triangles in texel space (part of the bake, timed alone);
- ``bake``: rasterise + colour every texel from the photos + dilate;
- ``export .obj`` / ``export .glb``: writing the files (atlas and texture given);
- reference: ``colour_mesh`` per-vertex colouring of the same mesh (the ratio's denominator).

Each figure is the best of ``--repeat`` runs, wall and CPU seconds (CPU includes
xatlas's worker threads).  Also printed: the colour error of the texture and of the
per-vertex colours against the noise-free shaded ground truth at random surface
points (0..255, mean absolute over channels).

    python benchmarks/bench_texture.py [--quick] [--size 2048] [--repeat N] [--screenshots]

``--screenshots`` writes ``tests/_screenshots/texture_baked.png`` (the texture) and
``tests/_screenshots/texture_render.png`` (photo 0 | the textured mesh rendered in that view).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def best_of(n, fn):
    """(result, best wall s, best cpu s) over n runs."""
    walls, cpus, out = [], [], None
    for _ in range(n):
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return out, min(walls), min(cpus)


def colour_errors(truth, mesh, at, img, vcol, n=20000, seed=0):
    """Mean |colour - truth| (0..255) of the texture and of the per-vertex colours at random surface points."""
    import trimesh
    from scipy.spatial import cKDTree

    from sketchfit.closure.texture import sample_texture

    rng = np.random.default_rng(seed)
    area = mesh.area_faces
    fi = rng.choice(len(mesh.faces), n, p=area / area.sum())
    r = rng.random((n, 2))
    flip = r.sum(axis=1) > 1
    r[flip] = 1 - r[flip]
    lam = np.column_stack([1 - r.sum(axis=1), r])
    pts = np.einsum("nk,nkc->nc", lam, mesh.vertices[mesh.faces[fi]])
    # Label and true normal of each point from dense samples of the true primitives.
    samples, normals, labels = [], [], []
    for p in truth.primitives:
        s, f = trimesh.sample.sample_surface(p["trimesh"], 200_000, seed=1)
        samples.append(s)
        normals.append(p["trimesh"].face_normals[f])
        labels.append(np.full(len(s), p["label"]))
    samples, normals, labels = map(np.concatenate, (samples, normals, labels))
    d, nb = cKDTree(samples).query(pts)
    near = d < 0.005 * truth.diagonal  # on a true surface (not Poisson's membrane)
    # The renderer shades viewer-facing normals: orient the true normal like the closed mesh's (outward).
    nrm = normals[nb]
    outward = mesh.face_normals[fi]
    nrm = np.where(np.einsum("ij,ij->i", nrm, outward)[:, None] < 0, -nrm, nrm)
    ref = 255.0 * truth.shaded(pts, nrm, labels[nb])
    tex = sample_texture(img, np.einsum("nk,nkc->nc", lam, at.uv[at.faces[fi]]))
    per_vertex = np.einsum("nk,nkc->nc", lam, vcol.astype(float)[mesh.faces[fi]])
    return (float(np.abs(tex - ref)[near].mean()), float(np.abs(per_vertex - ref)[near].mean()), float(near.mean()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="depth 7 closure (~47k faces), 1024 texture")
    ap.add_argument("--depth", type=int, default=None)
    ap.add_argument("--size", type=int, default=None, help="texture size (default 2048, quick 1024)")
    ap.add_argument("--repeat", type=int, default=None, help="runs per figure (default 3, full 1)")
    ap.add_argument("--screenshots", action="store_true")
    args = ap.parse_args(argv)

    from sketchfit.closure import close_primitives, colour_mesh
    from sketchfit.closure import texture as tx
    from sketchfit.scene import load_scene
    from sketchfit.synth import load_truth

    depth = args.depth or (7 if args.quick else 9)
    size = args.size or (1024 if args.quick else 2048)
    rep = args.repeat or (3 if args.quick else 1)
    d = ROOT / "examples" / "postbox"
    truth, scene = load_truth(d), load_scene(d)
    t = time.perf_counter()
    res = close_primitives(truth.meshes, depth=depth)
    if not res:
        print("closure failed:", res.reason)
        return 1
    mesh = res.mesh
    print(
        f"postbox closed mesh: depth {depth}, {len(mesh.faces)} faces, {len(mesh.vertices)} vertices "
        f"(closure {time.perf_counter() - t:.1f} s); {len(scene.views)} views "
        f"{scene.views[0].camera.width}x{scene.views[0].camera.height}; texture {size}^2; best of {rep}"
    )
    _ = mesh.vertex_normals  # cached once, outside every timing

    vcol, ref_w, ref_c = best_of(rep, lambda: colour_mesh(mesh, scene))
    at, a_w, a_c = best_of(rep, lambda: tx.atlas(mesh, texture_size=size))
    _, r_w, r_c = best_of(rep, lambda: tx.rasterise(at.texel_coords(), at.faces, size, tolerance=tx.COVER_TOLERANCE))
    (img, cov), b_w, b_c = best_of(
        rep, lambda: tx.bake_texture(mesh, at, scene, vertex_colours=vcol, return_coverage=True)
    )
    out = Path(tempfile.mkdtemp(prefix="bench_texture_"))
    _, o_w, o_c = best_of(rep, lambda: tx.export_textured(out / "postbox.obj", mesh, atlas_=at, texture=img))
    _, g_w, g_c = best_of(rep, lambda: tx.export_textured(out / "postbox.glb", mesh, atlas_=at, texture=img))
    sizes = {p.name: p.stat().st_size for p in out.iterdir()}

    print(
        f"atlas: {at.n_charts} charts, {at.stats['pieces']} pieces, xatlas {at.stats['xatlas_size']} scaled "
        f"{at.stats['scale']:.2f}, padding {at.padding_texels:.1f} texels, "
        f"texels covered {(cov > 0).mean():.1%}, seen by a photo {(cov == 1).sum() / max((cov > 0).sum(), 1):.1%}"
    )
    print(f"{'step':24s} {'wall_s':>8s} {'cpu_s':>8s} {'wall / colour_mesh':>19s}")
    for name, w, c in (
        ("colour_mesh (reference)", ref_w, ref_c),
        ("atlas (xatlas)", a_w, a_c),
        ("rasterise", r_w, r_c),
        ("bake (incl. rasterise)", b_w, b_c),
        ("export .obj+.mtl+.png", o_w, o_c),
        ("export .glb", g_w, g_c),
    ):
        print(f"{name:24s} {w:8.2f} {c:8.2f} {w / ref_w:18.2f}x")
    print("files:", ", ".join(f"{k} {v / 1e6:.1f} MB" for k, v in sorted(sizes.items())))
    et, ev, frac = colour_errors(truth, mesh, at, img, vcol)
    print(
        f"colour error vs shaded truth (0..255, {frac:.0%} of samples on a true surface): "
        f"texture {et:.2f}, per-vertex {ev:.2f}"
    )

    if args.screenshots:
        import cv2

        shots = ROOT / "tests" / "_screenshots"
        shots.mkdir(exist_ok=True)
        view = scene.views[0]
        rendered = tx.render_textured(view, at, img)
        photo = scene.image(view.name)
        cv2.imwrite(str(shots / "texture_baked.png"), img[:, :, ::-1])
        cv2.imwrite(str(shots / "texture_render.png"), np.hstack([photo, rendered])[:, :, ::-1])
        print("wrote", shots / "texture_baked.png", "and", shots / "texture_render.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
