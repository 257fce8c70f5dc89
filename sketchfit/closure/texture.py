"""A UV texture atlas for a mesh, a texture baked from the photos, and OBJ / glTF export.

Not in the paper (issue 6, "Beyond").  The steps, and why:

1. :func:`atlas`: xatlas cuts the mesh into charts and packs them into one
   square image.  xatlas's chart growing is superlinear in the size of a chart:
   on the postbox's 47k-face Poisson mesh its defaults took 28 s, 192k faces
   270 s.  Capping the chart area (``chart_area``, a fraction of the surface
   area, 1e-3 on meshes above 8000 faces) makes that 0.8 s and 2.8 s; it is
   still superlinear per mesh (792k faces: 30 s), so large meshes are also cut
   into spatially compact pieces of at most 50k faces that xatlas charts as
   separate meshes, in parallel (792k faces: 9-10 s wall, 16 s CPU on 2
   cores), the cuts becoming seams.  With a target ``resolution`` xatlas
   estimates the texel density as if the charts filled the image and then
   grows the image to fit (it came out 1.3 to 1.6 x wider than asked), so the
   uv are normalised by the atlas's real size and the whole atlas is scaled
   uniformly onto ``texture_size``; the padding asked of xatlas is raised
   1.25 x so about ``padding`` texels stay between charts (the measured gap is
   ``Atlas.padding_texels``).
2. :func:`bake_texture`: every atlas triangle is rasterised in texel space
   (vectorised bounding boxes and barycentric tests in numpy).  Texels whose
   centre is within ``0.75`` texel of a triangle are covered (conservative
   rasterisation: bilinear lookups near a chart's border then read texels of
   that chart, not padding); a texel's 3D point is the closest-to-barycentric
   point of its triangle (clamped barycentrics), its normal the interpolated
   vertex normal.  Those points are coloured by :func:`colour_mesh` itself
   (``points=``): the same visibility (ray casts against the mesh), view
   weights and blend / frontal modes as the per-vertex colours.  Texels no
   photo sees take the interpolated per-vertex colour.  Then the charts are
   dilated outward by ``padding`` texels (each gutter texel takes its nearest
   chart texel's colour), so bilinear and mipmapped lookups see no dark seams;
   texels farther out take the mean colour.
3. :func:`export_textured`: ``.obj`` (+ ``.mtl`` + ``.png`` beside it) or
   ``.glb`` (binary glTF, the PNG embedded), every file written atomically: on
   any error none of them is left, partial or whole.

UV convention: :attr:`Atlas.uv` is in [0, 1] with the origin at the *bottom
left* of the image (OBJ's and trimesh's convention; trimesh flips v to glTF's
top-left origin when it writes a .glb).  The baked image is stored top row
first, so texel (row r, column c) has its centre at
``u = (c + 0.5) / W, v = 1 - (r + 0.5) / H``.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np

from sketchfit.errors import InputError
from sketchfit.progress import Progress, SubProgress, report

__all__ = [
    "Atlas",
    "atlas",
    "rasterise",
    "bake_texture",
    "export_textured",
    "sample_texture",
    "render_textured",
    "DEFAULT_TEXTURE_SIZE",
    "DEFAULT_PADDING",
    "DEFAULT_CHART_AREA",
    "DEFAULT_PIECE_FACES",
]

DEFAULT_TEXTURE_SIZE = 2048
DEFAULT_PADDING = 4
# Max chart area as a fraction of the surface area.  Measured on the postbox's closed mesh (xatlas 0.0.11, this
# 2-core machine, CPU s): 47k faces 0.8 s, 192k faces 3.1 s with 762 charts and 71 % of the image used; without
# the cap 28 s and 270 s.
DEFAULT_CHART_AREA = 1e-3
CHART_CAP_FACES = 8000  # below this xatlas's uncapped charts take under a second
# Pieces given to xatlas as separate meshes: the 792k-face postbox mesh took 30 s in one piece, 8.7 s in 16.
DEFAULT_PIECE_FACES = 50_000
# Texels whose centre is this close (in texels) to a triangle are covered by it: half a texel's diagonal plus a
# margin, so a bilinear lookup anywhere in the triangle reads only texels of its own chart.
COVER_TOLERANCE = 0.75


@dataclass
class Atlas:
    """A mesh cut along seams with uv in one square texture.

    Attributes
    ----------
    vertices : (k, 3) float64
        The input vertices, duplicated along seams; world frame, scene units.
    faces : (m, 3) int64
        Indices into ``vertices``, one row per input face in the input order.
    uv : (k, 2) float64
        Texture coordinates in [0, 1], origin bottom left (OBJ / trimesh convention).
    vmapping : (k,) int64
        The input vertex each atlas vertex copies: ``vertices == mesh.vertices[vmapping]``.
    texture_size : int
        The image is ``texture_size`` x ``texture_size`` texels.
    padding_texels : float
        The gap xatlas kept between charts, in texels of the final image.
    n_charts : int
    utilization : float
        Fraction of the image covered by charts (xatlas's figure).
    time_s : float
        Wall time of xatlas.
    stats : dict
        xatlas's own atlas size, the padding asked of it, the scale onto ``texture_size``, the number of
        pieces and the chart-area cap used.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    vmapping: np.ndarray
    texture_size: int
    padding_texels: float = 0.0
    n_charts: int = 0
    utilization: float = 0.0
    time_s: float = 0.0
    stats: dict = field(default_factory=dict)

    def texel_coords(self) -> np.ndarray:
        """(k, 2) float: uv in texel units of the image, x right, y down (row 0 is the image's top row)."""
        s = float(self.texture_size)
        return np.column_stack([self.uv[:, 0] * s, (1.0 - self.uv[:, 1]) * s])


def _check_mesh(mesh, path=None):
    """Vertices (n, 3) float64 and faces (m, 3) int64 of a usable mesh, else InputError."""
    if mesh is None or not hasattr(mesh, "faces"):
        raise InputError(path, "expected a triangle mesh", field="mesh")
    v = np.asarray(mesh.vertices, np.float64).reshape(-1, 3)
    f = np.asarray(mesh.faces, np.int64).reshape(-1, 3)
    if len(f) == 0 or len(v) == 0:
        raise InputError(path, "the mesh has no faces: nothing to texture", field="mesh")
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(path, f"face indices outside 0..{len(v) - 1}", field="mesh.faces")
    if not np.isfinite(v).all():
        raise InputError(path, "the mesh has non-finite vertex coordinates", field="mesh.vertices")
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if not area.sum() > 0:
        raise InputError(path, "the mesh has zero surface area: nothing to texture", field="mesh")
    return v, f, area


def _split_faces(centres: np.ndarray, ids: np.ndarray, max_faces: int) -> list:
    """Faces cut into spatially compact pieces of at most ``max_faces`` (recursive median splits)."""
    if len(ids) <= max_faces:
        return [ids]
    c = centres[ids]
    ax = int(np.argmax(np.ptp(c, axis=0)))
    o = ids[np.argsort(c[:, ax], kind="stable")]
    h = len(o) // 2
    return _split_faces(centres, o[:h], max_faces) + _split_faces(centres, o[h:], max_faces)


def atlas(
    mesh,
    *,
    texture_size: int = DEFAULT_TEXTURE_SIZE,
    padding: int = DEFAULT_PADDING,
    resolution: int | None = None,
    chart_area: float | str | None = "auto",
    max_piece_faces: int = DEFAULT_PIECE_FACES,
    progress: Progress | None = None,
) -> Atlas:
    """A UV atlas of ``mesh`` with xatlas, packed into one square texture.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        World frame, scene units; at least one face of non-zero area.
    texture_size : int
        Side of the texture image, texels.
    padding : int
        Texels kept free between charts (bilinear-safe packing).
    resolution : int, optional
        The packing resolution asked of xatlas (default ``texture_size``); the result is scaled onto
        ``texture_size`` whatever xatlas returns.
    chart_area : float, ``"auto"`` or None
        Largest chart as a fraction of the surface area.  ``"auto"``: :data:`DEFAULT_CHART_AREA` on meshes of
        more than :data:`CHART_CAP_FACES` faces, none below (xatlas's defaults: fewer, larger charts, fast
        on small meshes, very slow on large ones, see the module docstring).  None or 0: no cap.
    max_piece_faces : int
        Larger meshes are cut into spatially compact pieces of at most this many faces, given to xatlas
        as separate meshes (its chart growing is superlinear per mesh, and it works on pieces in
        parallel); the cuts become chart seams.  0: never cut.
    progress : Progress, optional

    Returns
    -------
    Atlas

    Raises
    ------
    InputError
        Empty mesh, zero area, non-finite vertices, or a bad size.
    """
    if int(texture_size) < 8 or int(padding) < 0:
        raise InputError(
            None, f"texture_size must be >= 8 and padding >= 0, got {texture_size}, {padding}", field="texture_size"
        )
    try:
        import xatlas
    except ImportError:  # pragma: no cover - xatlas is a dependency
        raise InputError(None, "texture atlases need the 'xatlas' package (pip install xatlas)") from None
    v, f, area = _check_mesh(mesh)
    T = int(texture_size)
    res = int(resolution or T)
    if chart_area == "auto":
        chart_area = DEFAULT_CHART_AREA if len(f) > CHART_CAP_FACES else None
    report(progress, 0.0, f"atlas: {len(f)} faces")
    # Centred (float32 input): a mesh far from the origin keeps its precision.
    centre = v.mean(axis=0)
    vc = v - centre
    if max_piece_faces and len(f) > max_piece_faces:
        pieces = _split_faces(vc[f].mean(axis=1), np.arange(len(f)), int(max_piece_faces))
    else:
        pieces = [np.arange(len(f))]
    a = xatlas.Atlas()
    used = []
    for ids in pieces:
        u, inv = np.unique(f[ids], return_inverse=True)
        a.add_mesh(vc[u].astype(np.float32), inv.reshape(-1, 3).astype(np.uint32))
        used.append(u)
    co = xatlas.ChartOptions()
    if chart_area:
        co.max_chart_area = float(chart_area) * float(area.sum())
    po = xatlas.PackOptions()
    po.resolution = res
    po.bilinear = True
    # xatlas grows the atlas past `res` (see the module docstring): ask for more padding so that
    # roughly `padding` texels survive the scaling onto texture_size.
    po.padding = int(np.ceil(padding * 1.25 * res / T)) if padding else 0
    t0 = time.perf_counter()
    a.generate(co, po)
    dt = time.perf_counter() - t0
    if a.atlas_count != 1:
        raise InputError(
            None, f"xatlas made {a.atlas_count} atlas pages, expected 1 (try a larger texture_size)", field="mesh"
        )
    vmaps, uvs, faces = [], [], np.zeros((len(f), 3), np.int64)
    k = 0
    for i, (ids, u) in enumerate(zip(pieces, used)):
        vm, idx, uv = a[i]
        idx = np.asarray(idx, np.int64).reshape(-1, 3)
        if len(idx) != len(ids):
            raise InputError(None, f"xatlas returned {len(idx)} faces for {len(ids)}", field="mesh")
        faces[ids] = idx + k
        vmaps.append(u[np.asarray(vm, np.int64)])
        uvs.append(np.asarray(uv, np.float64).reshape(-1, 2))
        k += len(vm)
    vmap = np.concatenate(vmaps)
    uv = np.concatenate(uvs)
    # xatlas-python's uv are texel coordinates / (width, height), v growing with the image row; the
    # packed area is [0, w] x [0, h] texels.  Scale it uniformly onto the T x T image (keep the aspect),
    # and flip v to OBJ's bottom-left origin.
    w, h = int(a.width), int(a.height)
    s = T / max(w, h)
    uv = uv * np.array([w, h], np.float64) * (s / T)
    uv = np.clip(np.column_stack([uv[:, 0], 1.0 - uv[:, 1]]), 0.0, 1.0)
    report(progress, 1.0, f"atlas: {a.chart_count} charts in {dt:.1f} s")
    return Atlas(
        vertices=v[vmap],
        faces=faces,
        uv=uv,
        vmapping=vmap,
        texture_size=T,
        padding_texels=float(po.padding * s),
        n_charts=int(a.chart_count),
        utilization=float(a.utilization) * (w * h * s * s) / (T * T),
        time_s=dt,
        stats={
            "xatlas_size": [w, h],
            "xatlas_padding": int(po.padding),
            "scale": s,
            "pieces": len(pieces),
            "chart_area": chart_area,
        },
    )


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
    from sketchfit.closure.colour import bilinear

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
    progress: Progress | None = None,
) -> list[Path]:
    """Write ``mesh`` with a texture baked from the photos; the format from the suffix.

    - ``name.obj``: writes ``name.obj`` (v, vt, vn, f v/vt/vn), ``name.mtl`` (``map_Kd name.png``) and
      ``name.png`` beside it;
    - ``name.glb``: binary glTF 2.0, the PNG embedded as the PBR base colour texture.

    Every file is written to a temporary beside it and renamed only when all of them are complete:
    on any error (or :class:`Cancelled`) none of them is created or changed.

    Parameters
    ----------
    path : str or PathLike
        ``.obj`` or ``.glb``; its folder must exist.
    mesh : trimesh.Trimesh
        World frame, scene units.
    scene : Scene, optional
        The photos; not needed when ``atlas_`` and ``texture`` are given.
    texture_size, padding, chart_area
        As :func:`atlas`.
    mode, vertex_colours
        As :func:`bake_texture`.
    atlas_, texture : optional
        A ready atlas and its baked image (skips those steps).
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
    try:
        v, f, _ = _check_mesh(mesh, path)
    except InputError as e:
        raise InputError(path, e.message, e.field) from None
    if texture is not None and atlas_ is None:
        raise ValueError("texture= needs the atlas_ it was baked for")
    if atlas_ is None:
        try:
            atlas_ = atlas(
                mesh,
                texture_size=texture_size,
                padding=padding,
                chart_area=chart_area,
                progress=progress.sub(0.0, 0.3) if progress is not None else None,
            )
        except InputError as e:
            raise InputError(path, e.message, e.field) from None
    if texture is None:
        if scene is None:
            raise ValueError("export_textured needs the scene (photos) to bake the texture")
        texture = bake_texture(
            mesh,
            atlas_,
            scene,
            mode=mode,
            padding=padding,
            vertex_colours=vertex_colours,
            progress=progress.sub(0.3, 0.9) if progress is not None else None,
        )
    texture = np.ascontiguousarray(np.asarray(texture, np.uint8)[:, :, :3])
    report(progress, 0.9, f"texture: writing {path.name}")
    vn = _vertex_normals(mesh, v, f)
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
            t_glb.write_bytes(_glb_bytes(atlas_, vn[atlas_.vmapping], texture))
            written = [path]
    report(progress, 1.0, f"texture: wrote {', '.join(p.name for p in written)}")
    return written


def _glb_bytes(atlas_: Atlas, normals: np.ndarray, texture: np.ndarray) -> bytes:
    """Binary glTF of the atlas mesh with the texture as PBR base colour (trimesh's exporter)."""
    import io

    import trimesh
    from PIL import Image
    from trimesh.visual.material import PBRMaterial
    from trimesh.visual.texture import TextureVisuals

    # PNG through our encoder (so a failure there is caught like the OBJ's), then as a PIL image for trimesh.
    img = Image.open(io.BytesIO(_png_bytes(texture)))
    img.load()
    mat = PBRMaterial(baseColorTexture=img, metallicFactor=0.0, roughnessFactor=1.0, doubleSided=False)
    m = trimesh.Trimesh(
        atlas_.vertices,
        atlas_.faces,
        vertex_normals=normals,
        visual=TextureVisuals(uv=atlas_.uv, material=mat),
        process=False,
    )
    glb = m.export(file_type="glb")
    assert isinstance(glb, bytes)  # (trimesh returns bytes for binary formats)
    return glb
