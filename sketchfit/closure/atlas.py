"""A UV atlas for a mesh: xatlas charts packed into one square texture image.

:func:`atlas` hands the mesh to xatlas, which cuts it into charts and packs them.  xatlas's
chart growing is superlinear in a chart's size, so on meshes above :data:`CHART_CAP_FACES`
faces the chart area is capped (``chart_area``, a fraction of the surface area), and meshes
above ``max_piece_faces`` faces are cut into spatially compact pieces that xatlas charts as
separate meshes, in parallel (the cuts become seams).  xatlas grows the image past the
resolution asked of it, so the uv are normalised by the atlas's real size and the whole
atlas is scaled uniformly onto ``texture_size``; the padding asked of xatlas is raised
1.25 x so that about ``padding`` texels stay between charts (the measured gap is
:attr:`Atlas.padding_texels`).

UV convention: :attr:`Atlas.uv` is in [0, 1] with the origin at the *bottom left* of the
image (OBJ's and trimesh's convention).  :meth:`Atlas.texel_coords` gives texel units with
row 0 at the image's top: texel (row r, column c) has its centre at
``u = (c + 0.5) / W, v = 1 - (r + 0.5) / H``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from sketchfit.errors import InputError
from sketchfit.progress import Progress, report

__all__ = [
    "Atlas",
    "atlas",
    "DEFAULT_TEXTURE_SIZE",
    "DEFAULT_PADDING",
    "DEFAULT_CHART_AREA",
    "CHART_CAP_FACES",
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
