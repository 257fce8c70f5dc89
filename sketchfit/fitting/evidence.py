"""Trimming a primitive by what the cameras saw, so that it fills the holes (beyond the paper).

The paper trims a fitted surface at the data's minimum and maximum along its
principal axes.  That cuts off exactly what sketchfit is meant to predict: the
unseen top of a dome or a post box cap lies beyond the data's extent.  Here the
*untrimmed* primitive is trimmed by evidence instead.  For each face (tested
at its centroid, with its geometric normal):

- **supported**: a data point (the fit's own points) lies within ``tol`` of
  the face.  Kept; these faces seed the connected components that are kept.
- **seen empty**: not supported, and some view faces it
  (``normal . (camera centre - p) > 0``, not grazing), inside its image and
  not occluded by the cloud (the view's depth buffer of the occluders is not
  nearer than the face by more than ``tol``).  The camera looked and there was nothing: removed.
- **occluded**: not supported, facing some view inside its image, but
  hidden by other cloud geometry in every such view (e.g. the lower half of
  a cap inside the post box body).  Removed by default: it predicts no
  visible surface and would sit inside other primitives (``keep_occluded``
  keeps it).
- **buried**: not supported, facing no camera, and behind other cloud
  geometry in every view whose image holds it (the underside of a cap inside
  the body it sits on).  Removed by default, like ``occluded``.
- **unseen**: the rest: not supported and facing no camera (self-occluded:
  the top of a dome above all cameras, its far side).  This is the
  prediction: kept (``keep_backfacing``).

A camera that sees a face at a grazing angle (over ``grazing_deg``) does not
count as facing it (reconstruction yields few points there).  The occluders
are the cloud *minus the primitive's own points*, so that its near side does
not count as hiding its far side.

Finally only the connected components (face adjacency) that contain a
supported face are kept, which drops detached crumbs of prediction.
"""

from __future__ import annotations

import numpy as np

#: Faces are tested at a few points each (vertices, edge midpoints, centroid) for support.
_SUPPORT_BARY = np.array(
    [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.5, 0], [0, 0.5, 0.5], [0.5, 0, 0.5], [1 / 3, 1 / 3, 1 / 3]]
)


def face_support(mesh, points, tol: float) -> np.ndarray:
    """(k,) bool: faces with a point within about ``tol`` of them.

    The distance is measured from seven points of each face (vertices, edge
    midpoints, centroid), so it is exact to within half the face size; callers
    mesh finely enough (faces of about ``tol``).

    Parameters
    ----------
    mesh : trimesh.Trimesh
    points : (n, 3) float
        World frame.
    tol : float
        Scene units.
    """
    from scipy.spatial import cKDTree

    P = np.asarray(points, dtype=float).reshape(-1, 3)
    k = len(mesh.faces)
    if len(P) == 0 or k == 0:
        return np.zeros(k, dtype=bool)
    tri = np.asarray(mesh.vertices, dtype=float)[np.asarray(mesh.faces)]
    lo, hi = tri.reshape(-1, 3).min(axis=0) - tol, tri.reshape(-1, 3).max(axis=0) + tol
    P = P[np.all((P >= lo) & (P <= hi), axis=1)]
    if len(P) == 0:
        return np.zeros(k, dtype=bool)
    samples = np.einsum("sj,kjd->ksd", _SUPPORT_BARY, tri).reshape(-1, 3)
    d, _ = cKDTree(P).query(samples, k=1, distance_upper_bound=tol)
    return np.isfinite(d).reshape(k, -1).any(axis=1)


#: Views that see a face at more than this angle from its normal give no evidence about it.
GRAZING_DEG = 70.0


def classify_faces(
    mesh,
    views,
    cloud_points,
    *,
    tol: float,
    support_points=None,
    depth_buffers=None,
    grazing_deg: float = GRAZING_DEG,
    occluder_mask=None,
):
    """Evidence of each face: see the module docstring.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The untrimmed primitive, outward (or, for a surface seen from inside,
        inward) face normals: the side the cameras are meant to see.
    views : sequence of sketchfit.scene.View
    cloud_points : (n, 3) float
        The whole cloud; the occluders are its points except the support
        points (a primitive must not hide its own far side).
    tol : float
        Scene units: support distance and occlusion margin.
    support_points : (m, 3) float, optional
        The points whose proximity supports a face (the fit's own points);
        default ``cloud_points``.
    depth_buffers : sequence of DepthBuffer or None, optional
        One per view: the depth buffers of the *occluders*
        (:func:`sketchfit.geometry.visibility.depth_buffer`), reused when
        given; a None entry is built.
    grazing_deg : float
        A view counts as facing a face only when its ray is within this angle
        of the face normal: reconstruction yields few or no points on surfaces
        seen at grazing angles, so their emptiness is no evidence (without it
        the silhouette band of a cap, empty in every view, cuts the data off
        from the unseen far side).
    occluder_mask : (n,) bool, optional
        Which cloud points occlude; default: those that are not (exactly) a
        support point.

    Returns
    -------
    classes : dict of (k,) bool
        ``supported``, ``seen_empty``, ``occluded``, ``buried``, ``unseen``
        (a partition of the faces), and ``facing`` (some view faces it, in
        its image).
    """
    from scipy.spatial import cKDTree

    from sketchfit.geometry.projection import project_points
    from sketchfit.geometry.visibility import cloud_spacing, depth_buffer

    cloud = np.asarray(cloud_points, dtype=float).reshape(-1, 3)
    sup_pts = cloud if support_points is None else np.asarray(support_points, dtype=float).reshape(-1, 3)
    support = face_support(mesh, sup_pts, tol)
    c = np.asarray(mesh.triangles_center, dtype=float)
    n = np.asarray(mesh.face_normals, dtype=float)
    k = len(c)
    buffers = list(depth_buffers) if depth_buffers is not None else [None] * len(views)
    if len(buffers) != len(views):
        raise ValueError(f"depth_buffers has {len(buffers)} entries for {len(views)} views")
    occluders = None
    if any(b is None for b in buffers):
        if occluder_mask is None:
            if support_points is None:
                occluder_mask = np.ones(len(cloud), dtype=bool)
            else:
                d, _ = cKDTree(sup_pts).query(cloud, k=1, distance_upper_bound=1e-9 * (1 + np.abs(cloud).max()))
                occluder_mask = ~np.isfinite(d)
        occluders = cloud[np.asarray(occluder_mask, dtype=bool)]
    facing = np.zeros(k, dtype=bool)  # some view faces it (not grazing), in its image
    seen_free = np.zeros(k, dtype=bool)  # ... and is not occluded there
    in_some = np.zeros(k, dtype=bool)  # in some view's image (any orientation)
    free_some = np.zeros(k, dtype=bool)  # ... and not occluded there
    spacing = None
    todo = np.flatnonzero(~support)
    cos_min = float(np.cos(np.radians(grazing_deg)))
    for view, buf in zip(views, buffers):
        if len(todo) == 0:
            break
        pix, depth, in_image = project_points(view, c[todo])
        if not in_image.any():
            continue
        if buf is None:
            if spacing is None:
                spacing = cloud_spacing(cloud)
            buf = depth_buffer(view, occluders, spacing=spacing)
        ray = view.center - c[todo]
        front = (np.einsum("ij,ij->i", n[todo], ray) > cos_min * np.linalg.norm(ray, axis=1)) & in_image
        h, w = buf.zmin.shape
        idx = np.flatnonzero(in_image)
        j = np.minimum((pix[idx, 0] / buf.cell).astype(np.int64), w - 1)
        i = np.minimum((pix[idx, 1] / buf.cell).astype(np.int64), h - 1)
        free = np.zeros(len(todo), dtype=bool)
        free[idx] = depth[idx] <= buf.zmin[i, j] + tol
        in_some[todo[idx]] = True
        free_some[todo[free]] = True
        facing[todo[front]] = True
        seen_free[todo[front & free]] = True
    un = ~support
    seen_empty = un & seen_free
    occluded = un & facing & ~seen_free
    buried = un & ~facing & in_some & ~free_some
    unseen = un & ~facing & ~buried
    return {
        "supported": support,
        "seen_empty": seen_empty,
        "occluded": occluded,
        "buried": buried,
        "unseen": unseen,
        "facing": facing,
    }


def _components_with(mesh, keep: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """(k,) bool: faces of ``keep`` in a face-adjacency component that holds a seed face."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    k = len(mesh.faces)
    adj = np.asarray(mesh.face_adjacency)
    if len(adj):
        adj = adj[keep[adj[:, 0]] & keep[adj[:, 1]]]
    g = coo_matrix((np.ones(len(adj)), (adj[:, 0], adj[:, 1])) if len(adj) else ([], ([], [])), shape=(k, k))
    _, label = connected_components(g, directed=False)
    good = np.unique(label[keep & seeds])
    return keep & np.isin(label, good)


def trim_by_evidence(
    mesh,
    views,
    cloud_points,
    *,
    tol: float,
    depth_buffers=None,
    keep_backfacing: bool = True,
    keep_occluded: bool = False,
    support_points=None,
    grazing_deg: float = GRAZING_DEG,
    return_classes: bool = False,
    keep_within=None,
    exclude=None,
):
    """Trim an untrimmed primitive mesh to what the data support plus what no camera could see.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The untrimmed primitive (``fit_ellipsoid(..., trim=False)`` or
        ``ellipsoid_mesh(..., trim=False)``); its face normals face the side
        the cameras are meant to see.  Faces of about ``tol`` give a clean
        boundary.
    views : sequence of sketchfit.scene.View
    cloud_points : (n, 3) float
        The whole cloud (occluders), world frame.
    tol : float
        Scene units: a face within ``tol`` of a support point is supported;
        a face is occluded in a view when the cloud is nearer than it by more
        than ``tol``.
    depth_buffers : sequence of DepthBuffer, optional
        One per view: depth buffers of the occluders (the cloud without the
        support points), reused; built otherwise.
    keep_backfacing : bool
        Keep the unsupported faces that face away from every camera (the
        prediction; default True).
    keep_occluded : bool
        Keep the ``occluded`` and ``buried`` faces (default False: such faces
        are usually inside another object; True also keeps regions that an
        occluder in front hides from every camera facing them).
    support_points : (m, 3) float, optional
        The points that support faces (default ``cloud_points``); pass the
        fit's own points so that another object's points touching the
        primitive do not count.
    grazing_deg : float
        See :func:`classify_faces`.
    return_classes : bool
        Also return the classes of :func:`classify_faces` and the final mask.
    keep_within : (k,) bool, optional
        Faces kept whatever their class (still only in components with a supported face):
        :func:`evidence_trim_result` passes the faces inside the paper's trim box, so that the
        holes *within* the data's extent (glass the cameras saw empty, the shadow of an occluder
        in front) are filled, as the paper's trim fills them.
    exclude : (k,) bool, optional
        Faces never kept unless supported (:func:`evidence_trim_result`: the prediction below
        the data's lowest point).

    Returns
    -------
    mesh : trimesh.Trimesh or None
        The kept faces (vertex normals kept); None when no supported face is left.
    classes : dict, only with ``return_classes``
        :func:`classify_faces`'s masks plus ``kept`` (k,) bool.
    """
    import trimesh

    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a positive number, not {tol!r}")
    classes = classify_faces(
        mesh,
        views,
        cloud_points,
        tol=tol,
        support_points=support_points,
        depth_buffers=depth_buffers,
        grazing_deg=grazing_deg,
    )
    keep = classes["supported"].copy()
    if keep_backfacing:
        keep |= classes["unseen"]
    if keep_occluded:
        keep |= classes["occluded"] | classes["buried"]
    if keep_within is not None:
        keep |= np.asarray(keep_within, dtype=bool)
    if exclude is not None:
        keep &= ~np.asarray(exclude, dtype=bool) | classes["supported"]
    kept = _components_with(mesh, keep, classes["supported"])
    classes["kept"] = kept
    out = None
    if kept.any():
        faces = np.asarray(mesh.faces)[kept]
        used = np.unique(faces)
        remap = np.full(len(mesh.vertices), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        vn = np.asarray(mesh.vertex_normals)[used]
        out = trimesh.Trimesh(
            vertices=np.asarray(mesh.vertices)[used], faces=remap[faces], vertex_normals=vn, process=False
        )
    return (out, classes) if return_classes else out


def closed_ellipsoid(center, axes, radii, tol: float, *, resolution: int = 48, box=None, inward: bool = False):
    """A closed ellipsoid with faces of about ``tol`` and the faces inside a trim box.

    Parameters
    ----------
    center : (3,) float
    axes : (3, 3) float
        Unit rows.
    radii : (3,) float
    tol : float
        Scene units: the grid gets ``2 pi max(radii) / tol`` segments per turn (within
        [``resolution``, 192]).
    box : (3, 2) float, optional
        ``[lo, hi]`` along ``axes`` relative to ``center``: the data's extent (the paper's trim).
    inward : bool

    Returns
    -------
    mesh : trimesh.Trimesh
    within : (k,) bool or None
        Faces whose centroid is inside ``box``: surface between the data, a hole to fill
        whatever the cameras saw there.
    resolution : int
    """
    from sketchfit.fitting.ellipsoid import ellipsoid_mesh

    center, axes, radii = (np.asarray(v, dtype=float) for v in (center, axes, radii))
    res = int(np.clip(np.ceil(2 * np.pi * radii.max() / tol), int(resolution), 192))
    mesh, _ = ellipsoid_mesh(center, axes, radii, resolution=res, trim=False, inward=inward)
    within = None
    if box is not None:
        local = (np.asarray(mesh.triangles_center) - center) @ axes.T
        box = np.asarray(box, dtype=float)
        within = np.all((local >= box[:, 0]) & (local <= box[:, 1]), axis=1)
    return mesh, within, res


def ellipsoid_evidence_mesh(result, tol: float):
    """An ellipsoid fit's closed surface for :func:`evidence_trim_result` (the registry's ``evidence_ref``).

    :func:`closed_ellipsoid` of ``result.params``, with the fit's ``trim_box``, ``resolution`` and side.
    """
    return closed_ellipsoid(
        result.params["center"],
        result.params["axes"],
        result.params["radii"],
        tol,
        resolution=int(result.extra.get("resolution", 48)),
        box=result.extra.get("trim_box"),
        inward=bool(result.extra.get("seen_from_inside", False)),
    )


def evidence_trim_result(result, scene, points_used, *, tol: float | None = None, keep_occluded: bool = False):
    """Replace a FitResult's paper-trimmed mesh by the evidence-trimmed one.

    Rebuilds the closed surface from ``result.params`` by the kind's
    :attr:`~sketchfit.kinds.Kind.evidence_mesh` (finer than the fit's mesh
    when needed, so faces are about ``tol``), trims it with
    :func:`trim_by_evidence` against ``scene.points`` with ``points_used`` as
    the support, and records what it did in ``result.extra["evidence_trim"]``.
    A failed result, a kind without an ``evidence_mesh`` (the registry's), or a
    trim that leaves nothing returns ``result`` unchanged (the last with the
    reason recorded).

    Parameters
    ----------
    result : FitResult
        E.g. from :func:`sketchfit.fitting.ellipsoid.fit_ellipsoid`.
    scene : Scene
        ``views`` and ``points`` (the whole cloud).
    points_used : (m, 3) float
        The points the fit used.
    tol : float, optional
        Scene units; default ``max(3 * noise, 2 * spacing)`` with the noise the
        refinement's robust scale (else ``extra["noise"]``, else the fit's RMS) and the spacing that of
        ``points_used``.
    keep_occluded : bool
        See :func:`trim_by_evidence`.

    Returns
    -------
    FitResult
        The same object, ``mesh`` replaced; ``extra["evidence_trim"]``:
        ``tol``, ``faces`` (before), ``resolution``, the face counts
        ``supported``, ``seen_empty``, ``occluded``, ``buried``, ``unseen``,
        ``kept``, and ``paper_mesh`` (the mesh it replaced).
    """
    from sketchfit.geometry.frames import world_up
    from sketchfit.geometry.visibility import cloud_spacing
    from sketchfit.kinds import KINDS

    closed = KINDS[result.kind].evidence_mesh if result and result.kind in KINDS else None
    if closed is None:
        return result
    P = np.asarray(points_used, dtype=float).reshape(-1, 3)
    if tol is None:
        info = result.extra.get("refine") or {}
        noise = float(info.get("f_scale", result.extra.get("noise", result.rms)))
        tol = max(3.0 * noise, 2.0 * cloud_spacing(P))
    mesh, within, res = closed(result, tol)
    below = None
    up = world_up(v.R for v in scene.views)
    if up is not None:
        # Objects stand on something: nothing is predicted below the lowest of the fit's points
        # (the underside of a dome on the ground faces no camera, and the ground under it is not in
        # the cloud, so nothing else says it is not there).
        h = np.asarray(mesh.triangles_center) @ up
        below = h < float(np.percentile(P @ up, 1.0)) - tol
    trimmed, cls = trim_by_evidence(
        mesh,
        scene.views,
        scene.points,
        tol=tol,
        keep_occluded=keep_occluded,
        support_points=P,
        return_classes=True,
        keep_within=within,
        exclude=below,
    )
    record: dict = {
        "tol": float(tol),
        "faces": int(len(mesh.faces)),
        "resolution": res,
        **{
            k: int(np.count_nonzero(cls[k]))
            for k in ("supported", "seen_empty", "occluded", "buried", "unseen", "kept")
        },
        "within_box": int(np.count_nonzero(within)) if within is not None else None,
        "below_data": int(np.count_nonzero(below)) if below is not None else None,
    }
    if trimmed is None:
        record["reason"] = "no face is supported by the points: kept the paper's trim"
    else:
        record["paper_mesh"] = result.mesh
        result.mesh = trimmed
    result.extra["evidence_trim"] = record
    return result
