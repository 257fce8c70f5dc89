"""A texture baked from the photos into a mesh's UV atlas, and OBJ / glTF export.

1. :func:`sketchfit.closure.atlas.atlas` (re-exported here) makes the UV atlas.
2. :func:`bake_texture`: every atlas triangle is rasterised in texel space
   (:func:`rasterise`: vectorised bounding boxes and barycentric tests in numpy).  Texels
   whose centre is within :data:`COVER_TOLERANCE` texel of a triangle are covered
   (conservative rasterisation: bilinear lookups near a chart's border then read texels of
   that chart, not padding); a texel's 3D point is the closest-to-barycentric point of its
   triangle (clamped barycentrics), its normal the interpolated vertex normal.  Those
   points are coloured by :func:`colour_mesh` itself (``points=``): the same visibility
   (ray casts against the mesh), view weights and blend / frontal modes as the per-vertex
   colours.  Texels no photo sees take the interpolated per-vertex colour.  Then the
   charts are dilated outward by ``padding`` texels (each gutter texel takes its nearest
   chart texel's colour), so bilinear and mipmapped lookups see no dark seams; texels
   farther out take the mean colour.
3. :func:`export_textured`: ``.obj`` (+ ``.mtl`` + ``.png`` beside it) or ``.glb`` (binary
   glTF, the PNG embedded), every file written atomically: on any error none of them is
   left, partial or whole.  A .glb's positions are relative to a node translation, and with
   ``up`` a root node rotates the scene's frame to glTF's Y-up (or Z-up): the vertices are
   never rotated (:mod:`sketchfit.geometry.upaxis`).  :func:`bake` gives the atlas and the image
   for writers of the same bake (the USD stage, :mod:`sketchfit.closure.usd`).

UV convention: as :mod:`sketchfit.closure.atlas` (origin bottom left; trimesh flips v to
glTF's top-left origin when it writes a .glb).  The baked image is stored top row first.
"""

from __future__ import annotations

import contextlib
from os import PathLike
from pathlib import Path

import numpy as np

from sketchfit.closure.atlas import (
    CHART_CAP_FACES,
    DEFAULT_CHART_AREA,
    DEFAULT_PADDING,
    DEFAULT_PIECE_FACES,
    DEFAULT_TEXTURE_SIZE,
    Atlas,
    _check_mesh,
    atlas,
)
from sketchfit.errors import InputError
from sketchfit.progress import Progress, SubProgress, report

__all__ = [
    "Atlas",
    "atlas",
    "rasterise",
    "bake_texture",
    "bake",
    "export_textured",
    "sample_texture",
    "render_textured",
    "DEFAULT_TEXTURE_SIZE",
    "DEFAULT_PADDING",
    "DEFAULT_CHART_AREA",
    "DEFAULT_PIECE_FACES",
    "CHART_CAP_FACES",
]


# Texels whose centre is this close (in texels) to a triangle are covered by it: half a texel's diagonal plus a
# margin, so a bilinear lookup anywhere in the triangle reads only texels of its own chart.
COVER_TOLERANCE = 0.75


def rasterise(texel_xy: np.ndarray, faces: np.ndarray, size: int, *, tolerance: float = 0.0, chunk: int = 4_000_000):
    """Which triangle covers each texel of a ``size`` x ``size`` image, with barycentrics.

    Parameters
    ----------
    texel_xy : (k, 2) float
        Vertex positions in texel units, x right, y down; the centre of texel (row i, column j) is
        (j + 0.5, i + 0.5).
    faces : (m, 3) int
    size : int
    tolerance : float
        A texel is covered when its centre is inside the triangle or within ``tolerance`` texels of it
        (0: centres strictly inside or on an edge).  A texel several triangles cover goes to the one its
        centre is deepest inside.
    chunk : int
        Candidate texels tested at once (memory bound).

    Returns
    -------
    face : (size, size) int64
        The covering face, -1 where none.
    bary : (size, size, 3) float32
        Barycentric coordinates of the texel centre in that face, clamped to the triangle (>= 0, sum 1).
    count : (size, size) int32
        How many faces cover the texel (overlap diagnostics).
    """
    xy = np.asarray(texel_xy, np.float64)
    F = np.asarray(faces, np.int64).reshape(-1, 3)
    face_img = np.full(size * size, -1, np.int64)
    best = np.full(size * size, -np.inf)
    bary_img = np.zeros((size * size, 3), np.float32)
    count = np.zeros(size * size, np.int32)
    if len(F) == 0:
        return face_img.reshape(size, size), bary_img.reshape(size, size, 3), count.reshape(size, size)
    p0, p1, p2 = xy[F[:, 0]], xy[F[:, 1]], xy[F[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]  # twice the signed area
    ok = np.abs(det) > 1e-12
    # Edge lengths opposite each vertex: lambda_i * height_i is the signed distance to edge i.
    L = np.stack(
        [np.linalg.norm(p2 - p1, axis=1), np.linalg.norm(p2 - p0, axis=1), np.linalg.norm(p1 - p0, axis=1)], axis=1
    )
    height = np.abs(det)[:, None] / np.maximum(L, 1e-300)
    # Texel columns j with centre j + 0.5 in [min - tolerance, max + tolerance] (rows alike).
    lo = np.ceil(np.minimum(np.minimum(p0, p1), p2) - 0.5 - tolerance).astype(np.int64)
    hi = np.floor(np.maximum(np.maximum(p0, p1), p2) - 0.5 + tolerance).astype(np.int64)
    lo = np.clip(lo, 0, size - 1)
    hi = np.clip(hi, -1, size - 1)
    nx = np.where(ok, np.maximum(hi[:, 0] - lo[:, 0] + 1, 0), 0)
    ny = np.where(ok, np.maximum(hi[:, 1] - lo[:, 1] + 1, 0), 0)
    ncand = nx * ny
    ends = np.cumsum(ncand)
    start = 0
    while start < len(F):
        # Faces [start, stop) with about `chunk` candidates (at least one face).
        base = ends[start - 1] if start else 0
        stop = max(int(np.searchsorted(ends, base + chunk, side="right")), start + 1)
        fi = np.arange(start, stop)
        nc = ncand[fi]
        start = stop
        if nc.sum() == 0:
            continue
        cf = np.repeat(fi, nc)
        off = np.arange(int(nc.sum())) - np.repeat(np.cumsum(nc) - nc, nc)
        col = lo[cf, 0] + off % nx[cf]
        row = lo[cf, 1] + off // nx[cf]
        px, py = col + 0.5 - p0[cf, 0], row + 0.5 - p0[cf, 1]
        d = det[cf]
        l1 = (px * e2[cf, 1] - py * e2[cf, 0]) / d
        l2 = (e1[cf, 0] * py - e1[cf, 1] * px) / d
        lam = np.stack([1.0 - l1 - l2, l1, l2], axis=1)
        depth = (lam * height[cf]).min(axis=1)  # signed distance inside, texels
        keep = depth >= -tolerance - 1e-9
        if not keep.any():
            continue
        tex = (row * size + col)[keep]
        cf, lam, depth = cf[keep], lam[keep], depth[keep]
        np.add.at(count, tex, 1)
        # The deepest candidate per texel wins, across chunks too (equal depths: any of them).
        np.maximum.at(best, tex, depth)
        win = depth >= best[tex]
        tex, cf, lam = tex[win], cf[win], lam[win]
        lam = np.clip(lam, 0.0, None)
        lam /= lam.sum(axis=1, keepdims=True)
        face_img[tex] = cf
        bary_img[tex] = lam
    return face_img.reshape(size, size), bary_img.reshape(size, size, 3), count.reshape(size, size)


def _vertex_normals(mesh, v, f) -> np.ndarray:
    """(n, 3) unit vertex normals (area-weighted face normals; trimesh's when it has them)."""
    try:
        n = np.asarray(mesh.vertex_normals, np.float64)
        if n.shape == v.shape and np.isfinite(n).all():
            return n
    except Exception:  # pragma: no cover - a mesh-like object without trimesh's caches
        pass
    tri = v[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def _dilate(image: np.ndarray, mask: np.ndarray, padding: int) -> np.ndarray:
    """Charts grown outward: texels within ``padding`` of a chart take its nearest texel's colour.

    Texels farther out take the mean chart colour, so coarse mipmap levels blend towards a plausible
    colour rather than black.
    """
    from scipy.ndimage import distance_transform_edt

    out = image.copy()
    if mask.all() or not mask.any():
        return out
    dist, (ii, jj) = distance_transform_edt(~mask, return_indices=True)
    out[~mask] = np.round(image[mask].reshape(-1, 3).mean(axis=0)).astype(np.uint8)
    near = (~mask) & (dist <= padding + 0.5)
    out[near] = image[ii[near], jj[near]]
    return out


def bake_texture(
    mesh,
    atlas_: Atlas,
    scene,
    *,
    mode: str = "blend",
    padding: int | None = None,
    vertex_colours: np.ndarray | None = None,
    max_views: int | None = None,
    min_cos: float = 0.1,
    outlier: float = 30.0,
    occlusion: bool = True,
    chunk: int = 1_000_000,
    progress: Progress | None = None,
    return_coverage: bool = False,
):
    """Bake the photos into the atlas's texture image.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The mesh the atlas was made of (world frame); it is the occluder.
    atlas_ : Atlas
        From :func:`atlas` on ``mesh``.
    scene : Scene
        Views and photos.
    mode : ``"blend"`` or ``"frontal"``
        As :func:`sketchfit.closure.colour_mesh`.
    padding : int, optional
        Texels the charts are dilated by (default :data:`DEFAULT_PADDING`).
    vertex_colours : (n, 3) uint8, optional
        Per-vertex colours of ``mesh`` for the texels no photo sees (default: ``colour_mesh(mesh, scene)``,
        computed only when some texel is unseen).
    max_views, min_cos, outlier, occlusion
        Passed to :func:`colour_mesh`.
    chunk : int
        Texels coloured per call (memory: about 150 bytes per texel).
    progress : Progress, optional
    return_coverage : bool
        Also return the (H, W) int8 coverage: 0 empty, 1 seen by a photo, 2 vertex-colour fall-back.

    Returns
    -------
    (H, W, 3) uint8 RGB, row 0 the image's top (see the module docstring for the uv convention).
    """
    from sketchfit.closure.colour import colour_mesh

    if mode not in ("blend", "frontal"):
        raise ValueError(f"mode must be 'blend' or 'frontal', got {mode!r}")
    v, f, _ = _check_mesh(mesh)
    if len(atlas_.faces) != len(f) or atlas_.vmapping.max() >= len(v):
        raise InputError(None, "the atlas was not made from this mesh", field="atlas")
    pad = DEFAULT_PADDING if padding is None else int(padding)
    T = atlas_.texture_size
    report(progress, 0.0, "texture: rasterising")
    face_img, bary_img, _ = rasterise(atlas_.texel_coords(), atlas_.faces, T, tolerance=COVER_TOLERANCE)
    mask = face_img >= 0
    ti = np.flatnonzero(mask.ravel())
    fi = face_img.ravel()[ti]
    lam = bary_img.reshape(-1, 3)[ti].astype(np.float64)
    corner = atlas_.vmapping[atlas_.faces[fi]]  # (t, 3) input vertex of each corner
    pts = np.einsum("tk,tkc->tc", lam, v[corner])
    vn = _vertex_normals(mesh, v, f)
    nrm = np.einsum("tk,tkc->tc", lam, vn[corner])
    ln = np.linalg.norm(nrm, axis=1)
    bad = ln < 1e-9
    if bad.any():  # opposite vertex normals cancel: use the face normal
        tri = v[f[fi[bad]]]
        nrm[bad] = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        ln[bad] = np.linalg.norm(nrm[bad], axis=1)
    nrm /= np.maximum(ln, 1e-300)[:, None]
    report(progress, 0.05, f"texture: colouring {len(ti)} texels")
    col = np.zeros((len(ti), 3), np.uint8)
    seen = np.zeros(len(ti), bool)
    n_chunks = max(1, -(-len(ti) // int(chunk)))
    for c in range(n_chunks):
        sl = slice(c * int(chunk), min((c + 1) * int(chunk), len(ti)))
        sub = (
            SubProgress(progress, 0.05 + 0.85 * c / n_chunks, 0.05 + 0.85 * (c + 1) / n_chunks)
            if progress is not None
            else None
        )
        col[sl], seen[sl] = colour_mesh(
            mesh,
            scene,
            points=pts[sl],
            normals=nrm[sl],
            mode=mode,
            max_views=max_views,
            min_cos=min_cos,
            outlier=outlier,
            occlusion=occlusion,
            progress=sub,
            return_seen=True,
            fill_unseen=False,
        )
    if (~seen).any():
        if vertex_colours is None:
            vertex_colours = colour_mesh(
                mesh, scene, mode=mode, max_views=max_views, min_cos=min_cos, outlier=outlier, occlusion=occlusion
            )
        vc = np.asarray(vertex_colours, np.float64)[:, :3]
        un = ~seen
        col[un] = np.clip(np.rint(np.einsum("tk,tkc->tc", lam[un], vc[corner[un]])), 0, 255).astype(np.uint8)
    report(progress, 0.95, "texture: dilating")
    img = np.zeros((T * T, 3), np.uint8)
    img[ti] = col
    img = _dilate(img.reshape(T, T, 3), mask, pad)
    report(progress, 1.0, f"texture: {int(seen.sum())} of {len(ti)} texels seen")
    if return_coverage:
        cov = np.zeros(T * T, np.int8)
        cov[ti] = np.where(seen, 1, 2)
        return img, cov.reshape(T, T)
    return img


def sample_texture(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a texture at uv (origin bottom left, as :attr:`Atlas.uv`).

    Parameters
    ----------
    image : (H, W, c) array, row 0 the top
    uv : (n, 2) float in [0, 1]

    Returns
    -------
    (n, c) float32
    """
    from sketchfit.geometry.projection import bilinear

    h, w = image.shape[:2]
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    return bilinear(image, np.column_stack([uv[:, 0] * w, (1.0 - uv[:, 1]) * h]))


def render_textured(view, atlas_: Atlas, image: np.ndarray, background=(255, 255, 255)) -> np.ndarray:
    """Render the textured mesh into one view (ray cast per pixel, bilinear texture lookup, no shading).

    A check of the baked texture against the photo, headless and without OpenGL.

    Parameters
    ----------
    view : View
        Camera and pose; the output has its size, pixels in COLMAP's convention (distortion honoured).
    atlas_ : Atlas
    image : (H, W, 3) uint8
        The baked texture.

    Returns
    -------
    (h, w, 3) uint8 RGB
    """
    import trimesh

    centre = atlas_.vertices.mean(axis=0)
    m = trimesh.Trimesh(atlas_.vertices - centre, atlas_.faces, process=False)
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector
    except Exception:  # pragma: no cover
        from trimesh.ray.ray_triangle import RayMeshIntersector  # type: ignore[assignment]  # (same interface)
    W, H = int(view.camera.width), int(view.camera.height)
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    o, d = view.rays(np.column_stack([jj.ravel(), ii.ravel()]))
    tri, idx, loc = RayMeshIntersector(m).intersects_id(
        np.broadcast_to(o - centre, d.shape).copy(), d, multiple_hits=False, return_locations=True
    )
    out = np.empty((H * W, 3), np.uint8)
    out[:] = background
    if len(idx):
        bc = trimesh.triangles.points_to_barycentric(m.triangles[tri], loc)
        uv = np.einsum("nk,nkc->nc", bc, atlas_.uv[atlas_.faces[tri]])
        out[idx] = np.clip(np.rint(sample_texture(image, uv)[:, :3]), 0, 255).astype(np.uint8)
    return out.reshape(H, W, 3)


def _png_bytes(image: np.ndarray) -> bytes:
    """PNG encoding of an (H, W, 3) uint8 RGB image."""
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image[:, :, ::-1]))
    if not ok:  # pragma: no cover
        raise OSError("PNG encoding failed")
    return buf.tobytes()


def _obj_text(mesh_v, mesh_n, atlas_: Atlas, mtl_name: str) -> str:
    """OBJ text: welded v and vn (the input mesh's), vt per atlas vertex, f v/vt/vn (1-based)."""
    fv = atlas_.vmapping[atlas_.faces] + 1
    ft = atlas_.faces + 1
    parts = ["# sketchfit textured mesh\n", f"mtllib {mtl_name}\n", "usemtl material0\n"]
    parts.append(("v %.7g %.7g %.7g\n" * len(mesh_v)) % tuple(mesh_v.ravel()))
    parts.append(("vt %.7f %.7f\n" * len(atlas_.uv)) % tuple(atlas_.uv.ravel()))
    parts.append(("vn %.5f %.5f %.5f\n" * len(mesh_n)) % tuple(mesh_n.ravel()))
    tri = np.stack([fv, ft, fv], axis=2).reshape(-1, 9)  # per face: v/vt/vn x 3 corners
    parts.append(("f %d/%d/%d %d/%d/%d %d/%d/%d\n" * len(tri)) % tuple(tri.ravel()))
    return "".join(parts)


def bake(
    mesh,
    scene,
    *,
    atlas_: Atlas | None = None,
    texture_size: int = DEFAULT_TEXTURE_SIZE,
    padding: int = DEFAULT_PADDING,
    mode: str = "blend",
    chart_area: float | str | None = "auto",
    vertex_colours: np.ndarray | None = None,
    progress: Progress | None = None,
) -> tuple[Atlas, np.ndarray]:
    """The UV atlas of ``mesh`` (:func:`atlas`, unless ``atlas_`` is given) and the texture baked
    into it from the photos (:func:`bake_texture`): what :func:`export_textured` writes, for callers
    that write one bake twice (a .glb and a USD stage).

    Returns
    -------
    atlas_ : Atlas
    texture : (T, T, 3) uint8, row 0 the top
    """
    if atlas_ is None:
        atlas_ = atlas(
            mesh,
            texture_size=texture_size,
            padding=padding,
            chart_area=chart_area,
            progress=progress.sub(0.0, 1 / 3) if progress is not None else None,
        )
    img = bake_texture(
        mesh,
        atlas_,
        scene,
        mode=mode,
        padding=padding,
        vertex_colours=vertex_colours,
        progress=progress.sub(1 / 3, 1.0) if progress is not None else None,
    )
    return atlas_, img


def export_textured(
    path: str | PathLike,
    mesh,
    scene=None,
    *,
    texture_size: int = DEFAULT_TEXTURE_SIZE,
    padding: int = DEFAULT_PADDING,
    mode: str = "blend",
    chart_area: float | str | None = "auto",
    vertex_colours: np.ndarray | None = None,
    atlas_: Atlas | None = None,
    texture: np.ndarray | None = None,
    up: str | None = None,
    progress: Progress | None = None,
) -> list[Path]:
    """Write ``mesh`` with a texture baked from the photos; the format from the suffix.

    - ``name.obj``: writes ``name.obj`` (v, vt, vn, f v/vt/vn), ``name.mtl`` (``map_Kd name.png``) and
      ``name.png`` beside it, in the scene's frame (OBJ has no transform to carry a rotation);
    - ``name.glb``: binary glTF 2.0, the PNG embedded as the PBR base colour texture.  The positions
      are the scene's, relative to their bounding box's centre, which is the translation of the mesh's
      node ``closed`` (float32 positions keep a georeferenced scene's millimetres); with ``up`` that
      node hangs under a root node ``sketchfit_frame`` whose matrix is the rotation of
      :func:`sketchfit.geometry.upaxis.output_frame` (scene frame to glTF's: the scene's up, from the
      cameras or +z, becomes +Y for ``"y"``, +Z for ``"z"``), and whose ``extras`` say so
      (:meth:`OutputFrame.describe`).  The vertices themselves are never rotated: a reader that
      applies node transforms (every glTF viewer) shows the model upright, and the inverse of one
      matrix gives the scene's frame back.

    Every file is written to a temporary beside it and renamed only when all of them are complete:
    on any error (or :class:`Cancelled`) none of them is created or changed.

    Parameters
    ----------
    path : str or PathLike
        ``.obj`` or ``.glb``; its folder must exist.
    mesh : trimesh.Trimesh
        World frame, scene units.
    scene : Scene, optional
        The photos; not needed when ``atlas_`` and ``texture`` are given.  Its cameras give the up.
    texture_size, padding, chart_area
        As :func:`atlas`.
    mode, vertex_colours
        As :func:`bake_texture`.
    atlas_, texture : optional
        A ready atlas and its baked image (skips those steps; :func:`bake` makes both).
    up : ``"y"``, ``"z"`` or None
        The .glb's up axis ("y" is glTF's, what ``sketchfit fit`` writes by default); None: no
        rotation node, the scene's frame as it is.  Ignored for .obj.
    progress : Progress, optional

    Returns
    -------
    list of Path: the files written (OBJ, MTL, PNG; or the GLB).

    Raises
    ------
    InputError
        Unknown suffix, missing folder, empty or zero-area mesh: naming ``path``.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".obj", ".glb"):
        raise InputError(
            path,
            f"unknown textured-mesh format {path.suffix or '(no suffix)'!r}: "
            "expected .obj (with .mtl and .png) or .glb",
        )
    if not path.parent.is_dir():
        raise InputError(path, "the output folder does not exist")
    if up is not None and up not in ("y", "z"):
        raise ValueError(f"up must be 'y', 'z' or None, got {up!r}")
    try:
        v, f, _ = _check_mesh(mesh, path)
    except InputError as e:
        raise InputError(path, e.message, e.field) from None
    if texture is not None and atlas_ is None:
        raise ValueError("texture= needs the atlas_ it was baked for")
    if texture is None:
        if scene is None:
            raise ValueError("export_textured needs the scene (photos) to bake the texture")
        try:
            atlas_, texture = bake(
                mesh,
                scene,
                atlas_=atlas_,
                texture_size=texture_size,
                padding=padding,
                mode=mode,
                chart_area=chart_area,
                vertex_colours=vertex_colours,
                progress=progress.sub(0.0, 0.9) if progress is not None else None,
            )
        except InputError as e:
            raise InputError(path, e.message, e.field) from None
    assert atlas_ is not None  # (given with the texture, or made by bake)
    texture = np.ascontiguousarray(np.asarray(texture, np.uint8)[:, :, :3])
    report(progress, 0.9, f"texture: writing {path.name}")
    vn = _vertex_normals(mesh, v, f)
    frame = None
    if up is not None and suffix == ".glb":
        from sketchfit.geometry.upaxis import output_frame

        frame = output_frame([view.R for view in scene.views] if scene is not None else [], up)
    from sketchfit.io.atomic import atomic_path

    written: list[Path]
    with contextlib.ExitStack() as stack:
        # All temporaries are renamed together when the block ends normally, removed if it raises.
        if suffix == ".obj":
            mtl, png = path.with_suffix(".mtl"), path.with_suffix(".png")
            t_obj, t_mtl, t_png = (stack.enter_context(atomic_path(p)) for p in (path, mtl, png))
            t_obj.write_text(_obj_text(v, vn, atlas_, mtl.name), encoding="utf-8")
            t_mtl.write_text(
                "# sketchfit\nnewmtl material0\nKa 1.000 1.000 1.000\nKd 1.000 1.000 1.000\n"
                f"Ks 0.000 0.000 0.000\nd 1.0\nillum 1\nmap_Kd {png.name}\n",
                encoding="utf-8",
            )
            t_png.write_bytes(_png_bytes(texture))
            written = [path, mtl, png]
        else:
            t_glb = stack.enter_context(atomic_path(path))
            t_glb.write_bytes(_glb_bytes(atlas_, vn[atlas_.vmapping], texture, frame))
            written = [path]
    report(progress, 1.0, f"texture: wrote {', '.join(p.name for p in written)}")
    return written


#: the .glb's node names: the root that carries the up rotation, and the mesh's (its translation)
GLB_FRAME_NODE, GLB_MESH_NODE = "sketchfit_frame", "closed"


def _glb_bytes(atlas_: Atlas, normals: np.ndarray, texture: np.ndarray, frame=None) -> bytes:
    """Binary glTF of the atlas mesh with the texture as PBR base colour (trimesh's exporter).

    The scene graph: node :data:`GLB_MESH_NODE` (translation: the bounding box centre; positions
    relative to it) under :data:`GLB_FRAME_NODE` (matrix: ``frame.rotation``) when a ``frame``
    (:class:`sketchfit.geometry.upaxis.OutputFrame`) is given, else a root itself.
    """
    import io

    import trimesh
    from PIL import Image
    from trimesh.visual.material import PBRMaterial
    from trimesh.visual.texture import TextureVisuals

    # PNG through our encoder (so a failure there is caught like the OBJ's), then as a PIL image for trimesh.
    img = Image.open(io.BytesIO(_png_bytes(texture)))
    img.load()
    mat = PBRMaterial(baseColorTexture=img, metallicFactor=0.0, roughnessFactor=1.0, doubleSided=False)
    lo, hi = atlas_.vertices.min(axis=0), atlas_.vertices.max(axis=0)
    centre = (lo + hi) / 2.0
    m = trimesh.Trimesh(
        atlas_.vertices - centre,
        atlas_.faces,
        vertex_normals=normals,
        visual=TextureVisuals(uv=atlas_.uv, material=mat),
        process=False,
    )
    scene = trimesh.Scene()
    parent = scene.graph.base_frame
    if frame is not None:
        R = np.eye(4)
        R[:3, :3] = frame.rotation
        # A node of its own even for the identity (a Z-up scene written Z-up): readers find the frame's
        # description in its extras either way.
        scene.graph.update(frame_from=parent, frame_to=GLB_FRAME_NODE, matrix=R, metadata=frame.describe())
        parent = GLB_FRAME_NODE
    T = np.eye(4)
    T[:3, 3] = centre
    scene.add_geometry(m, geom_name=GLB_MESH_NODE, node_name=GLB_MESH_NODE, parent_node_name=parent, transform=T)
    glb = scene.export(file_type="glb")
    assert isinstance(glb, bytes)  # (trimesh returns bytes for binary formats)
    return glb
