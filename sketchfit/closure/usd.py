"""A USD stage of a fit: the primitives (analytic and trimmed), the closed mesh and the cameras.

:func:`export_usd` writes one ``.usdc`` (or ``.usda``) through usd-core (``pxr``)::

    /World                     Xform, the default prim; xformOp:orient = the up rotation
      Primitives/p000_cylinder Xform, customData sketchfit = kind, params (JSON), rms, n_points
        surface                UsdGeomCylinder / Sphere / Cone / Cube / Plane, purpose "guide"
        mesh                   UsdGeomMesh: the trimmed mesh, vertex normals
        curves                 UsdGeomBasisCurves (curve kinds: the fitted edge curves), guide
      Closed                   UsdGeomMesh: displayColor (vertex colours), with a texture its
                               st primvar (faceVarying) and material:binding
      Looks/ClosedMaterial     UsdPreviewSurface <- UsdUVTexture (FILE_texture.png beside it)
      Cameras/cam_000_jpg      UsdGeomCamera per photo

Frames and units.  Coordinates are the scene's; the rotation of
:func:`sketchfit.geometry.upaxis.output_frame` sits on ``/World`` (the scene's up, from the cameras or
+z, becomes the stage's ``upAxis``, Y or Z), never baked into the points.  Mesh points are
float32 relative to their bounding box's centre, which is the mesh's ``xformOp:translate``
(double): a georeferenced scene keeps its millimetres.  ``metersPerUnit`` is the caller's:
COLMAP and VisualSFM models carry no unit, so the pipeline writes 1.0 (metres, what
photogrammetry and sketchfit's synthetic scenes use) unless told otherwise.

Whole-surface kinds map to the UsdGeom prim of the same shape, placed by translate / orient /
scale ops: cylinder (radius, height, axis Z; an elliptic one scaled in x, y), sphere, cone (the
whole cone from its apex to ``extent[1]``, apex up its +Z axis as UsdGeomCone has it), box
(a Cube of size 2 scaled by the half sizes), plane (UsdGeomPlane over its extent), ellipsoid (a
unit Sphere scaled by the radii along its axes).  A torus has no UsdGeom prim: its mesh only.  The
analytic prim is the untrimmed surface, so it is a ``guide`` (shown in viewers on request, not
rendered); the trimmed ``mesh`` beside it is the geometry.

Cameras: USD's camera looks down -Z with +Y up, COLMAP's down +Z with +Y down, so the camera's
transform is world-from-camera times diag(1, -1, -1).  The intrinsics are the pinhole part of the
camera model (focal lengths, principal point) on a 36 mm-wide film: ``horizontalAperture`` 36,
``focalLength`` fx * 36 / width, ``verticalAperture`` height * focalLength / fy (so fx != fy is
kept), the principal point as aperture offsets.  USD has no lens distortion: the model's
distortion terms (k, k1, k2, p1, p2, k3-k6, VisualSFM's r) are dropped; each camera's
customData ``sketchfit`` keeps the model and all its parameters and ``max_distortion_px``, the
largest distance at the image border between where the photo shows a point and where the pinhole
camera puts it (0 for PINHOLE models).

The whole set of files (the stage, its texture) is written atomically (:mod:`sketchfit.io.atomic`).
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Sequence
from os import PathLike
from pathlib import Path

import numpy as np

# usd-core; imported with this module, which the pipeline imports only for ``fit --usd``.
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, UsdValidation, Vt  # type: ignore[import-untyped]

from sketchfit.errors import InputError
from sketchfit.progress import Progress, report

__all__ = ["export_usd", "validate_stage", "FILM_WIDTH_MM", "USD_SUFFIXES"]

#: the film width the cameras' apertures are expressed on (only the ratios to the focal length matter)
FILM_WIDTH_MM = 36.0
USD_SUFFIXES = (".usdc", ".usda", ".usd")
#: COLMAP's camera frame (x right, y down, z forward) from USD's (x right, y up, looking down -z)
_COLMAP_FROM_USD_CAMERA = np.diag([1.0, -1.0, -1.0])


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] to linear ones: USD's color3f values are linear (the rendering
    space), while photo colours are sRGB."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _proper(axes) -> np.ndarray:
    """(3, 3) rows -> a rotation whose columns are those rows (the third flipped if left-handed)."""
    R = np.array(axes, dtype=np.float64).reshape(3, 3).T
    if np.linalg.det(R) < 0:
        R[:, 2] = -R[:, 2]
    return R


def _set_trs(xf, translate=None, rotation=None, scale=None) -> None:
    """translate (double3), orient (quatd) and scale ops on a Xformable: ``x_parent = t + R diag(s) x``.

    ``rotation`` : (3, 3), columns are the local axes in the parent's frame.
    """
    if translate is not None:
        xf.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*map(float, translate)))
    if rotation is not None:
        # Gf matrices act on row vectors: their rows are the images of the local axes.
        q = Gf.Matrix3d(*np.asarray(rotation, np.float64).T.ravel().tolist()).ExtractRotation().GetQuat()
        xf.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(q)
    if scale is not None:
        xf.AddScaleOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*map(float, scale)))


def _define_mesh(stage, path: str, vertices, faces, normals=None, colours=None):
    """A UsdGeomMesh of triangles: float32 points relative to the bounding box centre (its translate op)."""
    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    centre = (v.min(axis=0) + v.max(axis=0)) / 2.0 if len(v) else np.zeros(3)
    local = np.ascontiguousarray(v - centre, np.float32)
    mesh = UsdGeom.Mesh.Define(stage, path)
    _set_trs(mesh, translate=centre)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(local))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(f), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(f.ravel(), np.int32)))
    # Triangles as they are: the default scheme (catmullClark) would round the mesh off.
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)  # trimesh's counter-clockwise outward faces
    if len(local):
        mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([local.min(axis=0), local.max(axis=0)])))
    if normals is not None:
        n = np.ascontiguousarray(np.asarray(normals, np.float32).reshape(-1, 3))
        if len(n) == len(v):
            mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(n))
            mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    if colours is not None:
        c = np.asarray(colours).reshape(len(v), -1)[:, :3].astype(np.float64) / 255.0
        pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
            "displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex
        )
        pv.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(_srgb_to_linear(c), np.float32)))
    return mesh


def _mesh_normals(mesh) -> np.ndarray | None:
    try:
        n = np.asarray(mesh.vertex_normals, np.float64)
    except Exception:  # pragma: no cover - a mesh-like object without trimesh's caches
        return None
    return n if n.shape == np.asarray(mesh.vertices).shape and np.isfinite(n).all() else None


def _mesh_colours(mesh) -> np.ndarray | None:
    vis = getattr(mesh, "visual", None)
    if vis is None or getattr(vis, "kind", None) != "vertex":
        return None
    c = np.asarray(vis.vertex_colors)
    return c if len(c) == len(mesh.vertices) else None


def _analytic(stage, path: str, kind: str, params: dict):
    """The UsdGeom prim of a whole-surface kind (FORMATS.md section 3's params), or None."""
    from sketchfit.geometry.frames import orthonormal_frame

    p = {k: np.asarray(v, np.float64) for k, v in params.items() if k != "curves"}
    if kind == "cylinder":
        point, axis = p["point"], p["axis"] / np.linalg.norm(p["axis"])
        t0, t1 = (float(x) for x in p["extent"])
        if "radii" in p and "axes" in p:
            e1 = p["axes"][0] / np.linalg.norm(p["axes"][0])
            R, scale, radius = np.column_stack([e1, np.cross(axis, e1), axis]), [*p["radii"], 1.0], 1.0
        else:
            R, scale, radius = np.column_stack(orthonormal_frame(axis)), None, float(p["radius"])
        prim = UsdGeom.Cylinder.Define(stage, path)
        prim.CreateRadiusAttr(radius)
        prim.CreateHeightAttr(t1 - t0)
        prim.CreateAxisAttr(UsdGeom.Tokens.z)
        prim.CreateExtentAttr([(-radius, -radius, -(t1 - t0) / 2), (radius, radius, (t1 - t0) / 2)])
        _set_trs(prim, point + axis * (t0 + t1) / 2, R, scale)
    elif kind == "sphere":
        prim = UsdGeom.Sphere.Define(stage, path)
        r = float(p["radius"])
        prim.CreateRadiusAttr(r)
        prim.CreateExtentAttr([(-r, -r, -r), (r, r, r)])
        _set_trs(prim, p["center"])
    elif kind == "ellipsoid":
        prim = UsdGeom.Sphere.Define(stage, path)
        prim.CreateRadiusAttr(1.0)
        prim.CreateExtentAttr([(-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)])
        _set_trs(prim, p["center"], _proper(p["axes"]), p["radii"])
    elif kind == "box":
        prim = UsdGeom.Cube.Define(stage, path)
        prim.CreateSizeAttr(2.0)
        prim.CreateExtentAttr([(-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)])
        _set_trs(prim, p["center"], _proper(p["axes"]), p["half_sizes"])
    elif kind == "cone":
        # UsdGeomCone: apex at +height/2 on its axis, base of `radius` at -height/2.  FORMATS' axis
        # runs from the apex into the cone, so the prim's +Z is minus that axis.
        apex, axis = p["apex"], p["axis"] / np.linalg.norm(p["axis"])
        h = float(p["extent"][1])
        r = h * float(np.tan(p["half_angle"]))
        prim = UsdGeom.Cone.Define(stage, path)
        prim.CreateRadiusAttr(r)
        prim.CreateHeightAttr(h)
        prim.CreateAxisAttr(UsdGeom.Tokens.z)
        prim.CreateExtentAttr([(-r, -r, -h / 2), (r, r, h / 2)])
        _set_trs(prim, apex + axis * h / 2, np.column_stack(orthonormal_frame(-axis)))
    elif kind == "plane":
        u, v = p["axes"][0], p["axes"][1]
        (u0, u1), (v0, v1) = p["extent"]
        prim = UsdGeom.Plane.Define(stage, path)
        prim.CreateWidthAttr(float(u1 - u0))  # along the prim's x (u)
        prim.CreateLengthAttr(float(v1 - v0))  # along its y (v)
        prim.CreateAxisAttr(UsdGeom.Tokens.z)
        prim.CreateExtentAttr([(-(u1 - u0) / 2, -(v1 - v0) / 2, 0.0), ((u1 - u0) / 2, (v1 - v0) / 2, 0.0)])
        _set_trs(prim, p["point"] + u * (u0 + u1) / 2 + v * (v0 + v1) / 2, np.column_stack([u, v, np.cross(u, v)]))
    else:
        return None
    prim.CreatePurposeAttr(UsdGeom.Tokens.guide)
    return prim


def _curves(stage, path: str, curves) -> None:
    """The fitted edge curves of a curve kind as linear BasisCurves (guides)."""
    pts = [np.asarray(c, np.float64).reshape(-1, 3) for c in curves]
    pts = [c for c in pts if len(c) >= 2]
    if not pts:
        return
    allp = np.concatenate(pts)
    centre = (allp.min(axis=0) + allp.max(axis=0)) / 2.0
    bc = UsdGeom.BasisCurves.Define(stage, path)
    bc.CreateTypeAttr(UsdGeom.Tokens.linear)
    _set_trs(bc, translate=centre)
    bc.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(allp - centre, np.float32)))
    bc.CreateCurveVertexCountsAttr([len(c) for c in pts])
    local = allp - centre
    bc.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([local.min(axis=0), local.max(axis=0)]).astype(np.float32)))
    bc.CreatePurposeAttr(UsdGeom.Tokens.guide)


def _max_distortion_px(camera) -> float:
    """Largest pixel distance, over the image border, between the photo (distorted) and the pinhole."""
    if not camera.has_distortion:
        return 0.0
    W, H = float(camera.width), float(camera.height)
    s = np.linspace(0.0, 1.0, 33)
    border = np.concatenate(
        [np.column_stack([s * W, np.zeros_like(s)]), np.column_stack([s * W, np.full_like(s, H)])]
        + [np.column_stack([np.zeros_like(s), s * H]), np.column_stack([np.full_like(s, W), s * H])]
    )
    rays = camera.cam_from_img(border)
    pinhole = rays[:, :2] @ np.diag(camera.focal) + np.asarray(camera.principal_point)
    d = np.linalg.norm(pinhole - border, axis=1)
    return float(np.nanmax(d)) if np.isfinite(d).any() else float("nan")


def _camera(stage, path: str, view, clip: tuple[float, float]):
    """A UsdGeomCamera with the view's pose and the pinhole part of its intrinsics."""
    cam = view.camera
    W, H = float(cam.width), float(cam.height)
    fx, fy = cam.focal
    cx, cy = cam.principal_point
    focal = fx * FILM_WIDTH_MM / W
    h_ap, v_ap = FILM_WIDTH_MM, H * focal / fy
    c = UsdGeom.Camera.Define(stage, path)
    c.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    c.CreateFocalLengthAttr(float(focal))
    c.CreateHorizontalApertureAttr(float(h_ap))
    c.CreateVerticalApertureAttr(float(v_ap))
    # The image's centre relative to the optical axis, on the film (x right, y up).
    c.CreateHorizontalApertureOffsetAttr(float((W / 2 - cx) * h_ap / W))
    c.CreateVerticalApertureOffsetAttr(float((cy - H / 2) * v_ap / H))
    c.CreateClippingRangeAttr(Gf.Vec2f(float(clip[0]), float(clip[1])))
    _set_trs(c, view.center, view.R.T @ _COLMAP_FROM_USD_CAMERA)
    info = {
        "image": str(view.name),
        "model": str(cam.model),
        "params": [float(x) for x in cam.params],
        "width": int(cam.width),
        "height": int(cam.height),
        "max_distortion_px": round(_max_distortion_px(cam), 4),
    }
    c.GetPrim().SetCustomDataByKey("sketchfit", info)
    return c


def _material(stage, looks: str, texture_asset: str):
    """UsdPreviewSurface whose diffuse colour is the texture looked up at the ``st`` primvar."""
    mat = UsdShade.Material.Define(stage, f"{looks}/ClosedMaterial")
    mp = mat.GetPath()
    pbr = UsdShade.Shader.Define(stage, mp.AppendChild("PreviewSurface"))
    pbr.CreateIdAttr("UsdPreviewSurface")
    pbr.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    pbr.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    mat.CreateSurfaceOutput().ConnectToSource(pbr.ConnectableAPI(), "surface")
    reader = UsdShade.Shader.Define(stage, mp.AppendChild("StReader"))
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    tex = UsdShade.Shader.Define(stage, mp.AppendChild("DiffuseTexture"))
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(texture_asset)
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
    tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    pbr.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    return mat


def _identifier(text: str, taken: set[str]) -> str:

    base = Tf.MakeValidIdentifier(text)
    name, k = base, 1
    while name in taken:
        k += 1
        name = f"{base}_{k}"
    taken.add(name)
    return name


def export_usd(
    path: str | PathLike,
    scene=None,
    results: Sequence = (),
    closed_mesh=None,
    *,
    up: str = "y",
    meters_per_unit: float = 1.0,
    texture=None,
    cameras: bool = True,
    progress: Progress | None = None,
) -> list[Path]:
    """Write a USD stage of a fit (layout, frames, units and cameras: the module docstring).

    What the GUI's File > Export USD calls: ``export_usd(path, scene, results, closed.mesh,
    texture=2048, progress=progress)`` (in a worker: the bake takes seconds), or with a bake it
    has already made for a .glb, ``texture=(atlas, image)``.

    Parameters
    ----------
    path : str or PathLike
        ``.usdc`` (binary crate), ``.usda`` (text) or ``.usd`` (crate); its folder must exist.
    scene : Scene, optional
        Its views become cameras, and give the up (:func:`sketchfit.geometry.upaxis.output_frame`);
        without one the stage has no cameras and the scene's up is taken as +z.
    results : sequence of FitResult
        In the session's order (prim ``p{index:03d}_{kind}``); failed fits are left out.
    closed_mesh : trimesh.Trimesh, optional
        The closed mesh, world frame; its vertex colours (if any) become ``displayColor``.
    up : ``"y"`` or ``"z"``
        The stage's upAxis.
    meters_per_unit : float
        The stage's metersPerUnit (1.0: the scene is in metres, or its unit is not known).
    texture : (Atlas, (T, T, 3) uint8) or int, optional
        A bake of ``closed_mesh`` (its faces in the same order), or the side in texels of one to
        bake from ``scene``'s photos here (:func:`sketchfit.closure.texture.bake`): written as
        ``FILE_texture.png`` beside the stage, bound through a UsdPreviewSurface, uv as the ``st``
        primvar.
    cameras : bool
        Write the views as cameras.
    progress : Progress, optional

    Returns
    -------
    list of Path: the stage, and the texture image when there is one.

    Raises
    ------
    InputError
        Unknown suffix or missing folder, naming ``path``.
    """
    from sketchfit.geometry.upaxis import output_frame
    from sketchfit.io.atomic import atomic_path

    path = Path(path)
    if path.suffix.lower() not in USD_SUFFIXES:
        raise InputError(
            path, f"unknown USD format {path.suffix or '(no suffix)'!r}: expected {', '.join(USD_SUFFIXES)}"
        )
    if not path.parent.is_dir():
        raise InputError(path, "the output folder does not exist")
    if not (np.isfinite(meters_per_unit) and meters_per_unit > 0):
        raise ValueError(f"meters_per_unit must be a positive number, got {meters_per_unit!r}")
    views = list(getattr(scene, "views", None) or [])
    frame = output_frame([v.R for v in views], up)
    report(progress, 0.0, f"USD: building {path.name}")

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up == "y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, float(meters_per_unit))
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    if not frame.is_identity:
        _set_trs(world, rotation=frame.rotation)
    world.GetPrim().SetCustomDataByKey("sketchfit:frame", json.dumps(frame.describe()))

    UsdGeom.Scope.Define(stage, "/World/Primitives")
    taken: set[str] = set()
    for i, r in enumerate(results):
        if not r or getattr(r, "mesh", None) is None:
            continue
        name = _identifier(f"p{i:03d}_{r.kind}", taken)
        base = f"/World/Primitives/{name}"
        params = r.report_params()
        group = UsdGeom.Xform.Define(stage, base)
        group.GetPrim().SetCustomDataByKey(
            "sketchfit",
            {
                "index": i,
                "kind": str(r.kind),
                "params": json.dumps(params),
                "n_points": int(r.n_points),
                "rms": float(r.rms),
            },
        )
        _analytic(stage, f"{base}/surface", r.kind, params)
        if "curves" in params:
            _curves(stage, f"{base}/curves", params["curves"])
        _define_mesh(stage, f"{base}/mesh", r.mesh.vertices, r.mesh.faces, normals=_mesh_normals(r.mesh))
    report(progress, 0.4, "USD: closed mesh")

    png_image = None
    tex_path = path.with_name(f"{path.stem}_texture.png")
    if closed_mesh is not None and len(closed_mesh.faces):
        mesh = _define_mesh(
            stage,
            "/World/Closed",
            closed_mesh.vertices,
            closed_mesh.faces,
            normals=_mesh_normals(closed_mesh),
            colours=_mesh_colours(closed_mesh),
        )
        if isinstance(texture, int) and not isinstance(texture, bool):
            from sketchfit.closure.texture import bake

            if scene is None:
                raise ValueError("texture=SIZE bakes from the photos: give the scene")
            colours = _mesh_colours(closed_mesh)
            texture = bake(
                closed_mesh,
                scene,
                texture_size=texture,
                vertex_colours=None if colours is None else colours[:, :3],
                progress=progress.sub(0.4, 0.9) if progress is not None else None,
            )
        if texture is not None:
            at, image = texture
            if len(at.faces) != len(closed_mesh.faces) or not np.array_equal(
                at.vmapping[at.faces], np.asarray(closed_mesh.faces)
            ):
                raise ValueError("texture: the atlas was not made from closed_mesh (faces differ)")
            st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
                "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying
            )
            # Atlas uv have their origin at the bottom left, as USD's st: no flip.
            st.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(at.uv, np.float32)))
            st.SetIndices(Vt.IntArray.FromNumpy(np.ascontiguousarray(np.asarray(at.faces).ravel(), np.int32)))
            UsdGeom.Scope.Define(stage, "/World/Looks")
            mat = _material(stage, "/World/Looks", f"./{tex_path.name}")
            UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)
            png_image = image
    report(progress, 0.9, "USD: cameras")

    if cameras and views:
        UsdGeom.Scope.Define(stage, "/World/Cameras")
        lo, hi = np.asarray(scene.bounds, np.float64)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        names: set[str] = set()
        for v in views:
            far = 2.0 * float(np.linalg.norm(corners - v.center, axis=1).max())
            _camera(stage, f"/World/Cameras/{_identifier('cam_' + str(v.name), names)}", v, (far * 1e-4, far))

    written = [path]
    with contextlib.ExitStack() as stack:
        t_stage = stack.enter_context(atomic_path(path))
        if png_image is not None:
            stack.enter_context(atomic_path(tex_path)).write_bytes(_encode_png(png_image))
            written.append(tex_path)
        # The temporary keeps the suffix, so the crate or text format follows from it.
        if not stage.GetRootLayer().Export(str(t_stage)):
            raise OSError(f"USD could not write {path}")
    report(progress, 1.0, f"USD: wrote {', '.join(p.name for p in written)}")
    return written


def _encode_png(image) -> bytes:
    """PNG of an (H, W, 3) uint8 RGB image, row 0 the top."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(np.asarray(image, np.uint8)[:, :, :3])).save(buf, format="PNG")
    return buf.getvalue()


def validate_stage(path: str | PathLike) -> list[str]:
    """usd-core's validators on a stage file: ``["ERROR name: message", ...]`` for errors, then warnings.

    Every validator the registry has (usdchecker's set: stage metadata, material bindings, shader
    inputs against their Sdr definitions, gprim encapsulation, missing assets, ...).  usd-core
    26 removed ``UsdUtils.ComplianceChecker``; ``UsdValidation`` is its successor.
    """
    stage = Usd.Stage.Open(str(path))
    if stage is None:  # pragma: no cover - Open raises on unreadable files
        return [f"ERROR open: cannot open {path}"]
    reg = UsdValidation.ValidationRegistry()
    errors = UsdValidation.ValidationContext(reg.GetOrLoadAllValidators()).Validate(stage)
    out = []
    for e in sorted(errors, key=lambda e: e.GetType() != UsdValidation.ValidationErrorType.Error):
        out.append(f"{str(e.GetType()).rsplit('.', 1)[-1].upper()} {e.GetName()}: {e.GetMessage()}")
    return out
