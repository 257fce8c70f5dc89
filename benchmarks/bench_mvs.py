"""Benchmark of structure from motion (pycolmap, CPU) and the CPU multi-view stereo.

    python3 benchmarks/bench_mvs.py [--quick] [--out DIR] [--skip-synth] [--skip-herzjesu]
                                    [--only-detail] [--detail-scenes NAME ...]

Prints, for each part, absolute times on this machine and their ratio to a
reference measured in the same run: one ``cv2.StereoSGBM`` pass over a
1024 x 768 random-texture pair with 128 disparities (``ref``).  Never gates
on time.

Parts
-----
1. A textured ray-cast scene (``sketchfit.mvs.synthetic``): ``reconstruct``
   from its photos (registration, mean reprojection error, camera centres
   after a similarity alignment to the true ones, in % of the scene
   diagonal), then ``densify`` of the reconstructed scene (cloud aligned by the
   same similarity) and of the true-camera scene: distance to the true
   surfaces in % of the diagonal.
2. ``sketchfit.synth`` scenes (true cameras): ``densify`` accuracy the same way,
   and whether ``reconstruct`` registers their photos (it does not: their
   smooth sine albedo gives SIFT too few distinctive features).
2b. The same scenes made with ``make_scene(..., detail=True)`` (fine seeded
   value-noise albedo; postbox, portico, ramp; postbox at scale 0.5 with
   ``--quick``): ``reconstruct`` from the images folder only (registered views,
   mean reprojection error, camera centres after a similarity (Umeyama)
   alignment of the centres, % of the diagonal), then ``densify`` of the
   reconstructed scene (cloud mapped by that similarity) and of the
   true-camera scene: points, median distance to the true surfaces and share
   beyond 2 % of the diagonal, wall and CPU times.
3. Herz-Jesu-P8 (../shared/data, real photos, 1536 x 1024): ``densify`` time,
   points, share of dense points within 2 cm of the sparse points' local
   plane, and a picture (``DIR/herzjesu_cloud.png``).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"


def reference_sgbm(w: int = 1024, h: int = 768) -> float:
    import cv2

    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur((rng.random((h, w + 64)) * 255).astype(np.uint8), (3, 3), 0)
    left, right = base[:, 64:].copy(), base[:, 32 : w + 32].copy()
    sgbm = cv2.StereoSGBM_create(0, 128, 5, P1=200, P2=800, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    sgbm.compute(left, right)  # warm-up
    t = time.perf_counter()
    sgbm.compute(left, right)
    return time.perf_counter() - t


def umeyama(A: np.ndarray, B: np.ndarray):
    """Similarity (s, R, t) with B ~ s R A + t."""
    ma, mb = A.mean(0), B.mean(0)
    Ac, Bc = A - ma, B - mb
    U, S, Vt = np.linalg.svd(Bc.T @ Ac / len(A))
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / (Ac**2).sum(1).mean()
    return s, R, mb - s * R @ ma


def surface_distance(meshes, points):
    from sketchfit.synth.metrics import SurfaceDistance

    return SurfaceDistance(meshes, n_samples=400_000)(points)


def cloud_stats(d: np.ndarray, diag: float) -> str:
    return (
        f"median {100 * np.median(d) / diag:.3f} % diag, > 2 % diag: {100 * np.mean(d > 0.02 * diag):.2f} %, "
        f"> 0.5 % diag: {100 * np.mean(d > 0.005 * diag):.1f} %"
    )


def row(label: str, seconds: float, ref: float, extra: str = "") -> None:
    print(f"  {label:<34s} {seconds:8.1f} s  {seconds / ref:7.1f} x ref  {extra}", flush=True)


def part_textured(tmp: Path, quick: bool, ref: float) -> None:
    from sketchfit.io.ply import read_ply
    from sketchfit.mvs.densify import densify_scene
    from sketchfit.mvs.reconstruct import reconstruct_scene
    from sketchfit.mvs.synthetic import render_test_scene
    from sketchfit.scene import load_scene

    n_views, size = (12, (480, 360)) if quick else (16, (640, 480))
    print(f"\n[1] textured ray-cast scene: {n_views} views {size[0]}x{size[1]}")
    truth = tmp / "tex_truth"
    info = render_test_scene(truth, n_views=n_views, size=size, seed=0)
    diag = info["diagonal"]
    photos = tmp / "tex_photos"
    shutil.copytree(truth / "images", photos)
    t = time.perf_counter()
    res = reconstruct_scene(photos, tmp / "tex_sfm")
    t_sfm = time.perf_counter() - t
    scene = load_scene(tmp / "tex_sfm")
    true_c = {v.name: v.center for v in info["views"]}
    A = np.array([v.center for v in scene.views])
    B = np.array([true_c[v.name] for v in scene.views])
    s, R, tt = umeyama(A, B)
    cerr = np.linalg.norm(s * A @ R.T + tt - B, axis=1)
    row(
        "reconstruct",
        t_sfm,
        ref,
        f"{len(res.registered)}/{n_views} registered, {res.n_points} points, reprojection "
        f"{res.mean_reprojection_error:.3f} px, camera centres max {100 * cerr.max() / diag:.3f} % / "
        f"mean {100 * cerr.mean() / diag:.3f} % diag",
    )
    for label, root, sim in (
        ("densify (reconstructed cameras)", tmp / "tex_sfm", (s, R, tt)),
        ("densify (true cameras)", truth, None),
    ):
        t = time.perf_counter()
        r = densify_scene(root)
        el = time.perf_counter() - t
        pts = read_ply(r.path).points
        if sim is not None:
            pts = sim[0] * pts @ sim[1].T + sim[2]
        d = surface_distance([info["mesh"]], pts)
        row(label, el, ref, f"{r.n_points} points, {cloud_stats(d, diag)}")


def part_synth(tmp: Path, quick: bool, ref: float) -> None:
    from sketchfit.io.ply import read_ply
    from sketchfit.mvs.densify import densify_scene
    from sketchfit.mvs.reconstruct import reconstruct_scene
    from sketchfit.synth import load_truth, make_scene

    names = ["postbox"] if quick else ["postbox", "portico", "ramp"]
    scale = 0.5 if quick else 1.0
    print(f"\n[2] sketchfit.synth scenes (true cameras), scale {scale}")
    for name in names:
        root = make_scene(name, tmp / f"synth_{name}", seed=0, scale=scale)
        truth = load_truth(root)
        t = time.perf_counter()
        r = densify_scene(root)
        el = time.perf_counter() - t
        d = surface_distance(
            list(truth.meshes) + [truth.ground_mesh] + list(truth.occluder_meshes), read_ply(r.path).points
        )
        row(f"densify {name}", el, ref, f"{r.n_points} points, {cloud_stats(d, truth.diagonal)}")
        if name == names[0]:
            t = time.perf_counter()
            try:
                rr = reconstruct_scene(root / "images", tmp / f"synth_{name}_sfm")
                msg = f"{len(rr.registered)} registered, reprojection {rr.mean_reprojection_error:.3f} px"
            except Exception as e:  # InputError when nothing registers
                msg = f"failed: {e}"
            row(f"reconstruct {name}", time.perf_counter() - t, ref, msg)


def part_synth_detail(tmp: Path, quick: bool, ref: float, names=None) -> None:
    """``sketchfit.synth`` scenes with the fine albedo detail: ``reconstruct`` from the photos, then ``densify``."""
    from sketchfit.io.ply import read_ply
    from sketchfit.mvs.densify import densify_scene
    from sketchfit.mvs.reconstruct import reconstruct_scene
    from sketchfit.scene import load_scene
    from sketchfit.synth import load_truth, make_scene

    names = names or (["postbox"] if quick else ["postbox", "portico", "ramp"])
    scale = 0.5 if quick else 1.0
    print(
        f"\n[2b] sketchfit.synth scenes with detail=True, scale {scale}: reconstruct from the photos "
        f"only, then densify the reconstructed scene (cloud mapped to the truth by the cameras' similarity)"
    )
    for name in names:
        root = make_scene(name, tmp / f"detail_{name}", seed=0, scale=scale, detail=True)
        truth = load_truth(root)
        size = truth.diagonal
        n_views = truth.data["sizes"]["views"]
        true_c = {v.name: v.center for v in load_scene(root).views}
        sfm = tmp / f"detail_{name}_sfm"
        t, c = time.perf_counter(), time.process_time()
        try:
            rr = reconstruct_scene(root / "images", sfm)
        except Exception as e:  # InputError when nothing registers
            row(f"reconstruct {name} (detail)", time.perf_counter() - t, ref, f"failed: {e}")
            continue
        el, cpu = time.perf_counter() - t, time.process_time() - c
        scene = load_scene(sfm)
        A = np.array([v.center for v in scene.views])
        B = np.array([true_c[v.name] for v in scene.views])
        sim = umeyama(A, B)
        cerr = np.linalg.norm(sim[0] * A @ sim[1].T + sim[2] - B, axis=1)
        row(
            f"reconstruct {name} (detail)",
            el,
            ref,
            f"{len(rr.registered)}/{n_views} registered, {rr.n_points} points, reprojection "
            f"{rr.mean_reprojection_error:.3f} px, camera centres max {100 * cerr.max() / size:.3f} % / "
            f"mean {100 * cerr.mean() / size:.3f} % diag; CPU {cpu:.1f} s",
        )
        meshes = list(truth.meshes) + [truth.ground_mesh] + list(truth.occluder_meshes)
        for label, sroot, s_ in (
            (f"densify {name} (detail, SfM cams)", sfm, sim),
            (f"densify {name} (detail, true cams)", root, None),
        ):
            t, c = time.perf_counter(), time.process_time()
            r = densify_scene(sroot)
            el, cpu = time.perf_counter() - t, time.process_time() - c
            pts = read_ply(r.path).points
            if s_ is not None:
                pts = s_[0] * pts @ s_[1].T + s_[2]
            d = surface_distance(meshes, pts)
            row(label, el, ref, f"{r.n_points} points, {cloud_stats(d, truth.diagonal)}; CPU {cpu:.1f} s")


def sparse_agreement(
    dense: np.ndarray, sparse: np.ndarray, k: int = 10, tol: float = 0.02, support: float = 0.3, n: int = 200_000
) -> tuple[float, float, float]:
    """Share of dense points within ``tol`` of the plane of their ``k`` nearest sparse points.

    Returns (share over all sampled points, share over supported points, supported share),
    "supported" meaning all k sparse neighbours lie within ``support`` metres.
    """
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0)
    q = dense[rng.choice(len(dense), min(n, len(dense)), replace=False)]
    dist, idx = cKDTree(sparse).query(q, k=k)
    nb = sparse[idx]
    c = nb.mean(axis=1)
    cov = np.einsum("nki,nkj->nij", nb - c[:, None], nb - c[:, None])
    _, vec = np.linalg.eigh(cov)
    normal = vec[:, :, 0]
    dplane = np.abs(np.sum((q - c) * normal, axis=1))
    ok = dplane < tol
    sup = dist[:, -1] < support
    return float(ok.mean()), float(ok[sup].mean()), float(sup.mean())


def render_cloud(points, colors, normals, view, cam, size, shade=False) -> np.ndarray:
    """(h, w, 3) uint8 RGB picture of the cloud seen by ``view`` (z-buffered 2 x 2 splats)."""
    w, h = size
    s = w / cam.width
    pc = view.cam_from_world(points)
    z = pc[:, 2]
    ok = z > 1e-6
    px = cam.img_from_cam(pc[ok]) * s
    zc = z[ok]
    if shade:
        # Lambert shading of the normals, lit from the camera's upper left (the light travels
        # into the scene; the normals face the cameras)
        light = view.R.T @ np.array([0.35, 0.45, 0.82])
        light /= np.linalg.norm(light)
        lam = np.clip(normals[ok] @ -light, 0, 1) * 0.8 + 0.2
        col = (np.stack([lam] * 3, axis=1) * np.array([235, 225, 205])).astype(np.uint8)
    else:
        col = colors[ok]
    img = np.full((h, w, 3), 255, np.uint8)
    zbuf = np.full((h, w), np.inf)
    order = np.argsort(-zc)  # far first: near points overwrite
    u = px[order, 0].astype(np.int64)
    v = px[order, 1].astype(np.int64)
    zc, col = zc[order], col[order]
    for du in (0, 1):
        for dv in (0, 1):
            uu, vv = u + du, v + dv
            m = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
            # numpy assigns repeated indices in order: the last (nearest) wins
            lin = vv[m] * w + uu[m]
            zz = zbuf.reshape(-1)
            near = zc[m] < zz[lin]
            img.reshape(-1, 3)[lin[near]] = col[m][near]
            zz[lin[near]] = zc[m][near]
    return img


def part_herzjesu(tmp: Path, quick: bool, ref: float, out_dir: Path) -> None:
    import cv2

    from sketchfit.io.ply import read_ply
    from sketchfit.mvs.densify import densify_scene
    from sketchfit.scene import load_scene
    from sketchfit.scene.camera import View

    data = SHARED / "herzjesu-p8"
    if not (data / "sparse" / "0").is_dir():
        print("\n[3] Herz-Jesu-P8: ../shared/data/herzjesu-p8 not found, skipped")
        return
    resolution = 768 if quick else 1536
    print(f"\n[3] Herz-Jesu-P8 (8 photos 1536x1024), densify at resolution {resolution}, 3 neighbours")
    root = tmp / "herzjesu"
    root.mkdir()
    (root / "images").symlink_to(data / "images")
    (root / "sparse").symlink_to(data / "sparse")
    sparse = load_scene(root)
    t, c = time.perf_counter(), time.process_time()
    r = densify_scene(root, resolution=resolution, neighbours=3)
    el, cpu = time.perf_counter() - t, time.process_time() - c
    ply = read_ply(r.path)
    tm = r.timings_s
    row(
        "densify",
        el,
        ref,
        f"{r.n_points} points; CPU {cpu:.1f} s (2 cores); stereo {tm['depth']:.1f} s, "
        f"fusion {tm['fuse']:.1f} s; budget 300 s: {'met' if el < 300 else 'NOT met'}",
    )
    all_, sup, share = sparse_agreement(ply.points, sparse.points)
    print(
        f"  agreement with the sparse surface (10 nearest sparse points' plane within 2 cm): "
        f"{100 * all_:.1f} % of points; {100 * sup:.1f} % of the {100 * share:.0f} % with sparse "
        f"support within 0.3 m"
    )

    # Picture: the photo, the cloud in the same view with its colours, the cloud from a
    # displaced virtual camera, shaded by its normals.
    v0 = sparse.view("0004.jpg")
    cam = v0.camera
    size = (768, 512)
    photo = cv2.resize(sparse.image("0004.jpg"), size, interpolation=cv2.INTER_AREA)
    a = render_cloud(ply.points, ply.colors, ply.normals, v0, cam, size)
    centre = np.median(ply.points, axis=0)
    ang = np.radians(30)
    up = -v0.R[1]
    # rotate the camera about the scene centre around the "up" axis, and raise it a little
    K = np.array([[0, -up[2], up[1]], [up[2], 0, -up[0]], [-up[1], up[0], 0]])
    Rot = np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K
    C = centre + Rot @ (v0.center - centre) + 0.15 * np.linalg.norm(v0.center - centre) * up
    z = centre - C
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    Rv = np.stack([x, y, z])
    b = render_cloud(ply.points, ply.colors, ply.normals, View("virtual", cam, Rv, -Rv @ C), cam, size, shade=True)
    pic = np.concatenate([photo, a, b], axis=1)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "herzjesu_cloud.png"
    cv2.imwrite(str(path), pic[:, :, ::-1])
    print(f"  picture: {path} (photo 0004 | cloud in view 0004, its colours | cloud from 30 deg aside, normal shading)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller scenes and resolution")
    ap.add_argument(
        "--out", default=str(Path(tempfile.gettempdir()) / "sketchfit-bench-mvs"), help="where the picture goes"
    )
    ap.add_argument("--skip-synth", action="store_true")
    ap.add_argument("--skip-herzjesu", action="store_true")
    ap.add_argument("--only-detail", action="store_true", help="run only part 2b (scenes with detail=True)")
    ap.add_argument(
        "--detail-scenes",
        nargs="*",
        default=None,
        help="part 2b scene names (default: postbox portico ramp; postbox with --quick)",
    )
    args = ap.parse_args()
    ref = reference_sgbm()
    print(f"reference: one StereoSGBM pass 1024x768, 128 disparities = {ref:.3f} s (ref)")
    with tempfile.TemporaryDirectory(prefix="sketchfit-bench-mvs-") as tmp:
        tmp = Path(tmp)
        if args.only_detail:
            part_synth_detail(tmp, args.quick, ref, args.detail_scenes)
            return 0
        if not args.skip_synth:
            part_textured(tmp, args.quick, ref)
            part_synth(tmp, args.quick, ref)
            part_synth_detail(tmp, args.quick, ref, args.detail_scenes)
        if not args.skip_herzjesu:
            part_herzjesu(tmp, args.quick, ref, Path(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
