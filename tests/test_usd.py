"""USD export (issue 21 item 1): ``sketchfit fit --usd`` on the example, and every whole-surface kind.

The stage is checked by usd-core's validators (:func:`sketchfit.closure.usd.validate_stage`: usd-core
26 has ``UsdValidation`` in place of ``UsdUtils.ComplianceChecker``) and reopened with
``Usd.Stage.Open``; its prims are compared with the fit's own files: the analytic prims' surfaces
against report.json's parameters, the meshes against the PLYs, the cameras' projections against
the scene's pinhole projection, the material's texture against the .glb's.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from sketchfit.closure import usd as su
from sketchfit.errors import InputError
from sketchfit.fitting.result import FitResult
from sketchfit.geometry.upaxis import Z_TO_Y
from tests.conftest import EXAMPLE

pxr = pytest.importorskip("pxr")
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdShade  # noqa: E402


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """``sketchfit fit --usd --texture glb`` on the bundled example (Poisson depth 6 for time)."""
    from sketchfit.cli import main
    from sketchfit.scene import load_scene

    out = tmp_path_factory.mktemp("usd") / "out"
    argv = ["fit", str(EXAMPLE), str(EXAMPLE / "session.json"), "--out", str(out), "--usd"]
    assert main([*argv, "--texture", "glb", "--texture-size", "256", "--depth", "6", "--quiet"]) == 0
    return out, load_scene(EXAMPLE), Usd.Stage.Open(str(out / "scene.usdc"))


def _to_world(prim, local) -> np.ndarray:
    """Local points of a prim through its whole transform (the stage's frame)."""
    M = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    return np.asarray(local, np.float64) @ M[:3, :3] + M[3, :3]  # Gf matrices act on row vectors


def _scene_points(stage, prim, local) -> np.ndarray:
    """... and back into the scene's frame (the inverse of /World's up rotation)."""
    frame = json.loads(stage.GetPrimAtPath("/World").GetCustomDataByKey("sketchfit:frame"))
    return _to_world(prim, local) @ np.asarray(frame["rotation"])  # x_scene = R^T x_stage


def _mesh_scene_points(stage, path) -> tuple[np.ndarray, np.ndarray]:
    prim = stage.GetPrimAtPath(path)
    m = UsdGeom.Mesh(prim)
    pts = np.asarray(m.GetPointsAttr().Get(), np.float64)
    faces = np.asarray(m.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    assert set(np.asarray(m.GetFaceVertexCountsAttr().Get()).tolist()) == {3}
    assert m.GetSubdivisionSchemeAttr().Get() == "none"
    return _scene_points(stage, prim, pts), faces


def test_stage_validates_and_reopens(fitted):
    out, scene, stage = fitted
    problems = su.validate_stage(out / "scene.usdc")
    assert [p for p in problems if p.startswith("ERROR")] == [], problems
    assert stage is not None and stage.GetDefaultPrim().GetPath() == Sdf.Path("/World")
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    rep = json.loads((out / "report.json").read_text())
    assert rep["usd"] == {"files": ["scene.usdc", "scene_texture.png"], "up_axis": "Y", "meters_per_unit": 1.0}
    # /World carries the rotation (scene z up -> stage +Y), nothing else does.
    M = np.array(UsdGeom.Xformable(stage.GetPrimAtPath("/World")).GetLocalTransformation())
    assert np.allclose(M[:3, :3].T, Z_TO_Y, atol=1e-12) and np.allclose(M[3, :3], 0)


def test_the_validators_can_fail(tmp_path):
    """The check is not vacuous: a stage without upAxis, or with a mistyped shader input, is reported."""
    stage = Usd.Stage.CreateNew(str(tmp_path / "bad.usda"))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    mat = UsdShade.Material.Define(stage, "/World/M")
    sh = UsdShade.Shader.Define(stage, "/World/M/S")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("roughness", Sdf.ValueTypeNames.String).Set("rough")
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    stage.GetRootLayer().Save()
    problems = " ".join(su.validate_stage(tmp_path / "bad.usda"))
    assert "MissingUpAxisMetadata" in problems and "roughness" in problems


def test_primitives_are_usdgeom_prims_on_the_fitted_surfaces(fitted):
    out, _, stage = fitted
    rep = json.loads((out / "report.json").read_text())
    kinds = {p["kind"]: p for p in rep["primitives"]}
    assert set(kinds) == {"cylinder", "ellipsoid"}
    t = np.linspace(0, 2 * np.pi, 13)
    for p in rep["primitives"]:
        base = f"/World/Primitives/p{p['index']:03d}_{p['kind']}"
        surface = stage.GetPrimAtPath(f"{base}/surface")
        assert UsdGeom.Imageable(surface).GetPurposeAttr().Get() == UsdGeom.Tokens.guide
        custom = stage.GetPrimAtPath(base).GetCustomDataByKey("sketchfit")
        assert custom["kind"] == p["kind"] and json.loads(custom["params"]) == p["params"]
        prm = {k: np.asarray(v) for k, v in p["params"].items()}
        if p["kind"] == "cylinder":
            cyl = UsdGeom.Cylinder(surface)
            r, h = cyl.GetRadiusAttr().Get(), cyl.GetHeightAttr().Get()
            local = np.concatenate(
                [np.column_stack([r * np.cos(t), r * np.sin(t), np.full_like(t, z)]) for z in (-h / 2, h / 2)]
            )
            x = _scene_points(stage, surface, local)
            d = x - prm["point"]
            along = d @ prm["axis"]
            radial = np.linalg.norm(d - np.outer(along, prm["axis"]), axis=1)
            assert np.allclose(radial, prm["radius"], rtol=1e-9)
            assert np.allclose(np.sort(along)[[0, -1]], prm["extent"], atol=1e-9)
        else:
            assert surface.GetTypeName() == "Sphere" and UsdGeom.Sphere(surface).GetRadiusAttr().Get() == 1.0
            u = np.random.default_rng(0).normal(size=(50, 3))
            x = _scene_points(stage, surface, u / np.linalg.norm(u, axis=1, keepdims=True))
            q = ((x - prm["center"]) @ prm["axes"].T) / prm["radii"]
            assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
        # The trimmed mesh beside it: the PLY's vertices and faces (float32 points relative to a double centre).
        ply = trimesh.load(out / p["mesh"], process=False)
        pts, faces = _mesh_scene_points(stage, f"{base}/mesh")
        assert np.array_equal(faces, ply.faces)
        assert np.abs(pts - ply.vertices).max() < 1e-6 * np.ptp(ply.vertices, axis=0).max()


def test_closed_mesh_colours_and_texture(fitted):
    from PIL import Image

    out, _, stage = fitted
    ply = trimesh.load(out / "closed.ply", process=False)
    pts, faces = _mesh_scene_points(stage, "/World/Closed")
    assert np.array_equal(faces, ply.faces)
    assert np.abs(pts - ply.vertices).max() < 1e-6 * np.ptp(ply.vertices, axis=0).max()
    prim = stage.GetPrimAtPath("/World/Closed")
    pv = UsdGeom.PrimvarsAPI(prim)
    dc = pv.GetPrimvar("displayColor")
    assert dc.GetInterpolation() == UsdGeom.Tokens.vertex
    srgb = np.asarray(ply.visual.vertex_colors)[:, :3] / 255.0
    assert np.allclose(np.asarray(dc.Get()), su._srgb_to_linear(srgb), atol=1e-6)
    # The material: PreviewSurface <- UVTexture(scene_texture.png) <- st, bound to the mesh.
    mat, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    assert mat.GetPath() == Sdf.Path("/World/Looks/ClosedMaterial")
    src = mat.GetSurfaceOutput().GetConnectedSources()[0][0].source
    shader = UsdShade.Shader(src.GetPrim())
    assert shader.GetIdAttr().Get() == "UsdPreviewSurface"
    tex = UsdShade.Shader(shader.GetInput("diffuseColor").GetConnectedSources()[0][0].source.GetPrim())
    asset = tex.GetInput("file").Get()
    assert asset.path == "./scene_texture.png" and (out / "scene_texture.png").is_file()
    # The same bake as the .glb's: same image, same uv at each face corner (glTF's v is flipped).
    glb = trimesh.load(out / "closed.glb", force="mesh", process=False)
    usd_img = np.asarray(Image.open(out / "scene_texture.png").convert("RGB"))
    assert np.array_equal(usd_img, np.asarray(glb.visual.material.baseColorTexture.convert("RGB")))
    st = pv.GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying
    corner_uv = np.asarray(st.Get(), np.float64)[np.asarray(st.GetIndices())].reshape(-1, 3, 2)
    assert np.abs(corner_uv - glb.visual.uv[glb.faces]).max() < 1e-6


def test_cameras_project_as_the_scene_does(fitted):
    """Each UsdGeomCamera puts the cloud's points where the view's pinhole (K [R | t]) does, within
    1e-3 px; the dropped distortion is recorded (SIMPLE_RADIAL: some pixels, PINHOLE: none)."""
    out, scene, stage = fitted
    frame = json.loads(stage.GetPrimAtPath("/World").GetCustomDataByKey("sketchfit:frame"))
    R = np.asarray(frame["rotation"])
    X = scene.points[:: max(1, len(scene.points) // 300)]
    assert len(scene.views) == 12
    for v in scene.views:
        prim = stage.GetPrimAtPath(f"/World/Cameras/{Tf.MakeValidIdentifier('cam_' + v.name)}")
        cam = UsdGeom.Camera(prim)
        fr = cam.GetCamera(Usd.TimeCode.Default()).frustum
        M = np.array(fr.ComputeViewMatrix() * fr.ComputeProjectionMatrix())
        h = np.column_stack([X @ R.T, np.ones(len(X))]) @ M
        ndc = h[:, :2] / h[:, 3:]
        usd_px = np.column_stack([(ndc[:, 0] + 1) / 2 * v.camera.width, (1 - ndc[:, 1]) / 2 * v.camera.height])
        xc = X @ v.R.T + v.t
        front = xc[:, 2] > 0
        pin = xc @ v.camera.K.T
        pin = pin[:, :2] / pin[:, 2:]
        assert np.abs(usd_px[front] - pin[front]).max() < 1e-3, v.name
        info = prim.GetCustomDataByKey("sketchfit")
        assert info["image"] == v.name and list(info["params"]) == list(v.camera.params)
        if v.camera.model == "PINHOLE":
            assert info["max_distortion_px"] == 0.0
        else:  # k = -0.045 at the corners of 800 x 600 px: about 12 px
            assert 5.0 < info["max_distortion_px"] < 20.0, info


def _result(kind, params, mesh):
    return FitResult(kind, True, params=params, n_points=100, rms=0.001, mesh=mesh)


def test_every_whole_surface_kind_maps_to_its_prim(tmp_path):
    """Sphere, cone, box, plane, elliptic cylinder, torus (no prim: mesh only) and a curve kind,
    exported from known parameters: each prim's surface reproduces them exactly."""
    rng = np.random.default_rng(3)
    Q = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
    a = Q[:, 2]
    results = [
        _result("sphere", {"center": [1.0, 2.0, 3.0], "radius": 0.5}, trimesh.creation.icosphere(2)),
        _result(
            "cone",
            {"apex": [0.5, -1.0, 2.0], "axis": a.tolist(), "half_angle": 0.3, "extent": [0.2, 1.4]},
            trimesh.creation.cone(0.4, 1.0),
        ),
        _result(
            "box",
            {"center": [0.0, 1.0, 0.0], "axes": Q.T.tolist(), "half_sizes": [0.3, 0.5, 0.7]},
            trimesh.creation.box(),
        ),
        _result(
            "plane",
            {
                "point": [0.0, 0.0, 1.0],
                "normal": Q[:, 2].tolist(),
                "axes": Q.T[:2].tolist(),
                "extent": [[-1.0, 2.0], [0.5, 1.5]],
            },
            trimesh.creation.box(),
        ),
        _result(
            "cylinder",
            {
                "point": [0.0, 0.0, 0.0],
                "axis": a.tolist(),
                "radii": [0.4, 0.2],
                "axes": Q.T[:2].tolist(),
                "extent": [-0.5, 1.0],
            },
            trimesh.creation.cylinder(0.3, 1.0),
        ),
        _result(
            "torus",
            {"center": [0, 0, 0], "axis": [0, 0, 1], "major_radius": 1.0, "minor_radius": 0.2},
            trimesh.creation.box(),
        ),
        _result(
            "extrude", {"curves": [[[0, 0, 0], [1, 0, 0], [2, 1, 0]], [[0, 0, 0], [0, 0, 1]]]}, trimesh.creation.box()
        ),
        FitResult.failure("sphere", "too few points"),
    ]
    path = tmp_path / "kinds.usda"
    assert su.export_usd(path, None, results, up="z") == [path]
    assert [p for p in su.validate_stage(path) if p.startswith("ERROR")] == []
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z  # no cameras: +z up, the identity frame
    assert not UsdGeom.Xformable(stage.GetPrimAtPath("/World")).GetOrderedXformOps()

    def surf(i, kind):
        return stage.GetPrimAtPath(f"/World/Primitives/p{i:03d}_{kind}/surface")

    s = surf(0, "sphere")
    assert UsdGeom.Sphere(s).GetRadiusAttr().Get() == 0.5 and np.allclose(_to_world(s, [[0, 0, 0]]), [[1, 2, 3]])
    c = surf(1, "cone")
    cone = UsdGeom.Cone(c)
    h, r = cone.GetHeightAttr().Get(), cone.GetRadiusAttr().Get()
    apex, base = _to_world(c, [[0, 0, h / 2], [0, 0, -h / 2]])
    assert np.allclose(apex, [0.5, -1.0, 2.0]) and np.allclose(base, apex + 1.4 * a)
    assert np.isclose(r, 1.4 * np.tan(0.3))
    rim = _to_world(c, [[r, 0, -h / 2], [0, r, -h / 2]])
    assert np.allclose(np.degrees(np.arccos((rim - apex) @ a / np.linalg.norm(rim - apex, axis=1))), np.degrees(0.3))
    b = surf(2, "box")
    corners = _to_world(b, [[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    local = (corners - [0.0, 1.0, 0.0]) @ Q
    assert np.allclose(np.abs(local), [0.3, 0.5, 0.7])
    pl = surf(3, "plane")
    plane = UsdGeom.Plane(pl)
    w, ln = plane.GetWidthAttr().Get(), plane.GetLengthAttr().Get()
    pc = _to_world(pl, [[-w / 2, -ln / 2, 0], [w / 2, ln / 2, 0]]) - [0.0, 0.0, 1.0]
    assert np.allclose(pc @ Q[:, :2], [[-1.0, 0.5], [2.0, 1.5]])
    cy = surf(4, "cylinder")
    cyl = UsdGeom.Cylinder(cy)
    hh = cyl.GetHeightAttr().Get()
    ring = _to_world(
        cy, np.column_stack([np.cos(np.linspace(0, 6, 20)), np.sin(np.linspace(0, 6, 20)), np.full(20, hh / 2)])
    )
    q = ring @ Q
    assert np.allclose((q[:, 0] / 0.4) ** 2 + (q[:, 1] / 0.2) ** 2, 1.0) and np.allclose(q[:, 2], 1.0)
    assert not surf(5, "torus").IsValid() and stage.GetPrimAtPath("/World/Primitives/p005_torus/mesh").IsValid()
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath("/World/Primitives/p006_extrude/curves"))
    assert list(curves.GetCurveVertexCountsAttr().Get()) == [3, 2]
    assert np.allclose(_to_world(curves.GetPrim(), np.asarray(curves.GetPointsAttr().Get()))[2], [2, 1, 0], atol=1e-6)
    assert not stage.GetPrimAtPath("/World/Primitives/p007_sphere").IsValid()  # the failed fit


def test_georeferenced_coordinates_keep_millimetres(tmp_path):
    """UTM-sized coordinates: float32 points relative to a double translation are exact to well under 1 mm."""
    mesh = trimesh.creation.icosphere(3, radius=2.0)
    mesh.vertices += [512_345.678, 5_412_345.321, 231.5]
    path = tmp_path / "geo.usdc"
    su.export_usd(path, None, [_result("sphere", {"center": [512_345.678, 5_412_345.321, 231.5], "radius": 2.0}, mesh)])
    stage = Usd.Stage.Open(str(path))
    pts, _ = _mesh_scene_points(stage, "/World/Primitives/p000_sphere/mesh")
    assert np.abs(pts - mesh.vertices).max() < 1e-5


def test_bad_input_and_atomic_writes(tmp_path, monkeypatch):
    with pytest.raises(InputError, match="unknown USD format") as e:
        su.export_usd(tmp_path / "a.fbx")
    assert str(tmp_path / "a.fbx") in str(e.value)
    with pytest.raises(InputError, match="folder does not exist"):
        su.export_usd(tmp_path / "no" / "a.usdc")
    mesh = trimesh.creation.icosphere(2)
    from sketchfit.closure.atlas import atlas

    at = atlas(mesh, texture_size=64)
    with pytest.raises(ValueError, match="atlas was not made"):
        su.export_usd(tmp_path / "x.usdc", None, [], mesh.subdivide(), texture=(at, np.zeros((64, 64, 3), np.uint8)))

    def boom(image):
        raise OSError("disk full")

    monkeypatch.setattr(su, "_encode_png", boom)
    with pytest.raises(OSError, match="disk full"):
        su.export_usd(tmp_path / "x.usdc", None, [], mesh, texture=(at, np.zeros((64, 64, 3), np.uint8)))
    assert list(tmp_path.iterdir()) == []


def test_gf_quaternion_of_a_frame_matches_the_matrix():
    """_set_trs's orient op: the rotation USD composes is the frame given (columns = local axes)."""
    stage = Usd.Stage.CreateInMemory()
    xf = UsdGeom.Xform.Define(stage, "/X")
    Q = trimesh.transformations.random_rotation_matrix(np.random.default_rng(9).random(3))[:3, :3]
    su._set_trs(xf, translate=[1, 2, 3], rotation=Q, scale=[2, 3, 4])
    M = np.array(xf.GetLocalTransformation())
    assert np.allclose(M[:3, :3].T, Q @ np.diag([2, 3, 4]), atol=1e-12) and np.allclose(M[3, :3], [1, 2, 3])
    assert isinstance(xf.GetOrderedXformOps()[1].Get(), Gf.Quatd)


def _to_local(prim, world) -> np.ndarray:
    M = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    return (np.asarray(world, np.float64) - M[3, :3]) @ np.linalg.inv(M[:3, :3])


def test_real_fits_of_the_new_kinds_lie_on_their_prims(tmp_path):
    """Sphere, box and cone fitted by sketchfit.fitting from sampled surfaces: the points the fit saw,
    taken into each UsdGeom prim's own frame, lie on that prim's surface as USD defines it (sphere
    |x| = radius; cube max |x_i| = size / 2; cone radius * (height / 2 - z) / height at z, apex at +z)."""
    from sketchfit.fitting import fit_surface

    rng = np.random.default_rng(21)
    sphere = trimesh.creation.icosphere(4, radius=0.5)
    sphere.vertices += [1.0, 2.0, 3.0]
    box = trimesh.creation.box([0.6, 1.0, 1.4])
    box.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
    cone = trimesh.creation.cone(0.4, 1.0, sections=64)
    turn = trimesh.transformations.random_rotation_matrix(rng.random(3))
    cone.apply_transform(turn)
    base_normal = turn[:3, :3] @ [0.0, 0.0, -1.0]  # trimesh's cone stands on a disc at z = 0
    samples, results = [], []
    for kind, mesh in (("sphere", sphere), ("box", box), ("cone", cone)):
        P, fi = trimesh.sample.sample_surface(mesh, 4000, seed=len(results))
        N = mesh.face_normals[fi]
        if kind == "cone":  # the mantle only (the base is a disc, not the cone's surface)
            keep = N @ base_normal < 0.99
            P, N = P[keep], N[keep]
        r = fit_surface(kind, P, N)
        assert r, r.reason
        samples.append(P)
        results.append(r)
    path = tmp_path / "fits.usdc"
    su.export_usd(path, None, results)
    stage = Usd.Stage.Open(str(path))
    for i, (r, P) in enumerate(zip(results, samples)):
        prim = stage.GetPrimAtPath(f"/World/Primitives/p{i:03d}_{r.kind}/surface")
        q = _to_local(prim, P @ Z_TO_Y.T)  # the stage is Y-up: /World turns the scene's +z to +Y
        if r.kind == "sphere":
            d = np.linalg.norm(q, axis=1) - UsdGeom.Sphere(prim).GetRadiusAttr().Get()
        elif r.kind == "box":
            d = np.abs(q).max(axis=1) - UsdGeom.Cube(prim).GetSizeAttr().Get() / 2  # (in units of the half sizes)
        else:
            c = UsdGeom.Cone(prim)
            h, rad = c.GetHeightAttr().Get(), c.GetRadiusAttr().Get()
            d = np.linalg.norm(q[:, :2], axis=1) - rad * (h / 2 - q[:, 2]) / h
            assert q[:, 2].max() <= h / 2 + 1e-6 and q[:, 2].min() >= -h / 2 - 1e-3
        assert np.sqrt(np.mean(d**2)) < 1e-3, (r.kind, np.sqrt(np.mean(d**2)))


def test_a_failed_stage_is_reported_and_the_rest_written(tmp_path, monkeypatch, capsys):
    """``fit --usd`` whose stage cannot be made: exit 2, one line naming the USD step, the other files and
    report.json (with ``usd_error``) written all the same."""
    from sketchfit.cli import main

    def broken(*args, **kwargs):
        raise RuntimeError("no stage today")

    monkeypatch.setattr(su, "export_usd", broken)
    out = tmp_path / "out"
    argv = ["fit", str(EXAMPLE), str(EXAMPLE / "session.json"), "--out", str(out), "--no-close", "--usd", "--quiet"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["sketchfit: error: usd: RuntimeError: no stage today (everything else was written)"]
    rep = json.loads((out / "report.json").read_text())
    assert rep["usd_error"] == "RuntimeError: no stage today" and "usd" not in rep
    assert (out / "primitives" / "000_cylinder.ply").is_file() and not (out / "scene.usdc").exists()


def test_gui_call_bakes_from_the_photos_and_cancels_cleanly(tmp_path, sphere_scene):
    """``export_usd(..., texture=SIZE)`` (File > Export USD): the bake from the scene's photos is the
    stage's material; Cancel during the bake leaves no file."""
    from sketchfit.errors import Cancelled
    from sketchfit.progress import Progress

    sc, sphere, _ = sphere_scene
    path = tmp_path / "gui.usdc"
    files = su.export_usd(path, sc, [], sphere, texture=64)
    assert files == [path, tmp_path / "gui_texture.png"]
    assert [p for p in su.validate_stage(path) if p.startswith("ERROR")] == []
    stage = Usd.Stage.Open(str(path))
    st = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/Closed")).GetPrimvar("st")
    assert len(st.GetIndices()) == 3 * len(sphere.faces)
    assert len(stage.GetPrimAtPath("/World/Cameras").GetChildren()) == len(sc.views)

    def on(fraction, message):
        if fraction >= 0.5:
            prog.cancel()

    prog = Progress(on)
    with pytest.raises(Cancelled):
        su.export_usd(tmp_path / "c.usdc", sc, [], sphere, texture=64, progress=prog)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gui.usdc", "gui_texture.png"]
