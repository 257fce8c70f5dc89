"""The 3D view: the cloud, the cameras, the live selection and the fitted meshes.

Built on pyvistaqt's :class:`QtInteractor`.  Software OpenGL (llvmpipe) takes
~0.3-0.6 s to draw a million points, so the view is careful:

- render on demand only (no auto-update timer), coalesced by a 15 ms
  single-shot timer: many changes in one event-loop turn cost one render;
- level of detail: while the camera moves, and right after a pen lift, a
  subsample of at most :data:`LOD_POINTS` points is drawn instead of the full
  cloud (chosen by :func:`sketchfit.app.lod.display_subsets`); the workspace
  previews the selection on exactly those points (:meth:`show_preview`) before
  the whole cloud's is ready;
- a highlight change writes the colour array of the existing actors in place
  (``Modified()``) and renders once; the cloud is never re-uploaded for it.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pyvista as pv
from PySide6.QtCore import QTimer, Signal
from PySide6.QtGui import QColor, QPainter
from PySide6.QtWidgets import QFrame, QVBoxLayout, QWidget
from pyvistaqt import QtInteractor

from sketchfit.app.lod import LOD_POINTS, MAX_POINTS, display_subsets  # noqa: F401 - re-exported

BG_TOP, BG_BOTTOM = "#30343a", "#17191c"
FRUSTUM_COLOR, CAMERAS_COLOR = "#ffd166", "#8a9099"


def hex_rgb(color: str) -> np.ndarray:
    c = QColor(color)
    return np.array([c.red(), c.green(), c.blue()], dtype=np.float32)


def frustum_lines(view, scale: float) -> pv.PolyData:
    """A camera as a pyramid of lines: apex at the centre, base through the image corners.

    Parameters
    ----------
    view : sketchfit.scene.View
    scale : float
        Distance of the base from the centre, scene units.
    """
    w, h = view.camera.width, view.camera.height
    corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=float)
    c, d = view.rays(corners)
    # rays() returns unit directions: put the base on the plane z_cam = scale.
    zc = d @ view.R[2]
    base = c + d * (scale / np.maximum(zc, 1e-6))[:, None]
    up = c + (base[0] + base[1] - 2 * c) / 2 * 1.15  # a tick on the top edge: which way is up
    pts = np.vstack([c, base, up])
    lines = np.array([2, 0, 1, 2, 0, 2, 2, 0, 3, 2, 0, 4, 2, 1, 2, 2, 2, 3, 2, 3, 4, 2, 4, 1, 2, 1, 5, 2, 2, 5])
    return pv.PolyData(pts, lines=lines)


def trimesh_to_pv(mesh) -> pv.PolyData:
    """A trimesh.Trimesh as pyvista PolyData, with its vertex normals and colours."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    faces = np.hstack([np.full((len(f), 1), 3, np.int64), f]).ravel()
    poly = pv.PolyData(v, faces)
    try:
        poly.point_data["Normals"] = np.asarray(mesh.vertex_normals, dtype=np.float32)
        poly.point_data.active_normals_name = "Normals"
    except Exception:  # normals are a nicety
        pass
    try:
        vc = np.asarray(mesh.visual.vertex_colors)
        if vc.shape == (len(v), 4) and mesh.visual.kind == "vertex":
            poly.point_data["rgb"] = vc[:, :3].astype(np.uint8)
    except Exception:
        pass
    return poly


class View3D(QWidget):
    """The point cloud with live selection, cameras and meshes.

    Signals
    -------
    rendered(float)
        After each render, with its duration in seconds.
    """

    rendered = Signal(float)

    def __init__(self, parent: QWidget | None = None):
        super().__init__(parent)
        self.frame = QFrame(self)
        self.frame.setFrameShape(QFrame.Shape.NoFrame)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.frame)
        flay = QVBoxLayout(self.frame)
        flay.setContentsMargins(0, 0, 0, 0)
        self.plotter = QtInteractor(parent=self.frame, auto_update=False, multi_samples=0)
        flay.addWidget(self.plotter.interactor)
        # pyvistaqt's interactor adds any dropped file as a mesh (pyvista.read); the window's own
        # drop (scenes, clouds, sessions) must get it instead.
        self.plotter.setAcceptDrops(False)
        self.plotter.set_background(BG_BOTTOM, top=BG_TOP)
        # No FXAA: it costs a third of a frame with software GL; points need none.
        self._closed = False
        self._render_timer = QTimer(self)
        self._render_timer.setSingleShot(True)
        self._render_timer.setInterval(15)
        self._render_timer.timeout.connect(self.render_now)
        self.last_render_s = 0.0
        self.render_count = 0
        # After a quick level-of-detail render, the full cloud is drawn once the
        # artist pauses (postponed while the pen moves: a full software render
        # blocks the GUI thread for a few hundred ms).
        self._refine_timer = QTimer(self)
        self._refine_timer.setSingleShot(True)
        self._refine_timer.setInterval(700)
        self._refine_timer.timeout.connect(self._refine)

        self.scene = None
        self._base_rgb: np.ndarray | None = None  # (n, 3) uint8 scene colours
        self._full_idx = self._lod_idx = None  # display subsets (indices into the scene)
        self._full = self._lod = None  # PolyData
        self._full_actor = self._lod_actor = None
        self._cams_actor = self._frustum_actor = None
        self._mesh_actors: dict[object, object] = {}
        self._closed_actor = None
        self.highlight_color: str | None = None
        self.show_all_cameras = True
        self.show_primitives = True
        self._interacting = False
        self._cloud_visible = True
        self._install_lod_observers()

    # ------------------------------------------------------------------ lifecycle

    def close_view(self) -> None:
        """Close the interactor (a never-closed interactor segfaults at teardown)."""
        if self._closed:
            return
        self._closed = True
        self._render_timer.stop()
        self.plotter.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def request_render(self) -> None:
        """Render soon, once, however many changes arrive before then."""
        if not self._closed and not self._render_timer.isActive():
            self._render_timer.start()

    def render_now(self) -> None:
        if self._closed:
            return
        t0 = time.perf_counter()
        self.plotter.render_window.Render() if self.plotter.render_window is not None else None
        self.last_render_s = time.perf_counter() - t0
        self.render_count += 1
        self.rendered.emit(self.last_render_s)

    # ------------------------------------------------------------------ level of detail

    def _install_lod_observers(self) -> None:
        iren = getattr(self.plotter, "iren", None)
        if iren is None:
            return
        inter = iren.interactor
        inter.AddObserver("StartInteractionEvent", lambda *a: self._set_interacting(True))
        inter.AddObserver("EndInteractionEvent", lambda *a: self._set_interacting(False))
        # Styles fire interaction events on themselves; pyvista may swap the style later.
        style = inter.GetInteractorStyle()
        if style is not None:
            style.AddObserver("StartInteractionEvent", lambda *a: self._set_interacting(True))
            style.AddObserver("EndInteractionEvent", lambda *a: self._set_interacting(False))

    def _set_interacting(self, on: bool) -> None:
        self._interacting = on
        if self._lod_actor is None:
            return
        if on:
            self._refine_timer.stop()
            self._show_lod(True)
        else:
            self._refine_timer.start(150)

    def _refine(self) -> None:
        if self._closed or self._interacting or self._lod_actor is None:
            return
        if self._lod_actor.GetVisibility():
            self._show_lod(False)
            self.render_now()

    def postpone_refine(self) -> None:
        """The artist is busy (drawing): keep the quick view a little longer."""
        if self._refine_timer.isActive():
            self._refine_timer.start(700)

    @property
    def showing_lod(self) -> bool:
        return self._lod_actor is not None and bool(self._lod_actor.GetVisibility())

    # ------------------------------------------------------------------ the cloud

    def set_scene(self, scene, subsets: tuple | None = None) -> None:
        """Show ``scene``'s cloud and cameras; resets the camera to see everything.

        ``subsets``: the points drawn at rest and at the level of detail, as
        :func:`~sketchfit.app.lod.display_subsets` gives them (the workspace's, so that its
        preview selects exactly the level-of-detail points); default: chosen here the same way.
        """
        self.plotter.clear_actors()
        self._mesh_actors.clear()
        self._closed_actor = self._cams_actor = self._frustum_actor = None
        self.scene = scene
        pts = np.asarray(scene.points, dtype=np.float32)
        n = len(pts)
        self._full_idx, self._lod_idx = subsets if subsets is not None else display_subsets(n)
        self._scene_rgb = np.asarray(scene.colors, dtype=np.uint8).reshape(-1, 3)
        self._base_rgb = self._scene_rgb
        self._last_highlight = (None, None)
        self._full = pv.PolyData(pts[self._full_idx])
        self._full.point_data["rgb"] = self._base_rgb[self._full_idx].copy()
        size = 2.0 if n > 200_000 else (3.0 if n > 20_000 else 4.0)
        self._full_actor = self.plotter.add_mesh(
            self._full,
            scalars="rgb",
            rgb=True,
            point_size=size,
            render_points_as_spheres=False,
            lighting=False,
            reset_camera=False,
            render=False,
            name="cloud",
        )
        if self._lod_idx is not None:
            self._lod = pv.PolyData(pts[self._lod_idx])
            self._lod.point_data["rgb"] = self._base_rgb[self._lod_idx].copy()
            self._lod_actor = self.plotter.add_mesh(
                self._lod,
                scalars="rgb",
                rgb=True,
                point_size=size + 1.0,
                lighting=False,
                reset_camera=False,
                render=False,
                name="cloud_lod",
            )
            self._lod_actor.SetVisibility(False)
        else:
            self._lod = self._lod_actor = None
        self._cam_scale = 0.08 * max(scene.diagonal, 1e-9) if n else 1.0
        self._update_cameras()
        self.reset_camera(scene.views[0] if scene.views else None)

    @property
    def lod_indices(self) -> np.ndarray | None:
        """Indices (into the scene's cloud) of the level-of-detail points, or None (small cloud)."""
        return self._lod_idx

    def show_preview(self, weights: np.ndarray, color: str) -> bool:
        """Show a preview highlight on the level-of-detail cloud at once (weights per LOD point).

        The full cloud keeps its previous tint until :meth:`show_highlight_now`
        brings the full selection.  Returns False when there is no LOD cloud.
        """
        if self._lod is None or self._full is None or not self._cloud_visible:
            return False
        self._show_lod(True)
        self._refine_timer.start(700)
        base = self._base_rgb[self._lod_idx]
        a = (0.9 * np.clip(np.asarray(weights, np.float32), 0, 1))[:, None]
        out = base.astype(np.float32) * (0.45 + 0.15 * a) * (1 - a) + hex_rgb(color) * a
        self._lod.point_data["rgb"][:] = np.clip(out, 0, 255).astype(np.uint8)
        self._lod.GetPointData().GetArray("rgb").Modified()
        self._lod.Modified()
        self._render_timer.stop()
        self.render_now()
        return True

    @property
    def n_displayed(self) -> int:
        return 0 if self._full_idx is None else len(self._full_idx)

    def set_highlight(self, probability: np.ndarray | None, color: str | None) -> None:
        """Tint the cloud by per-point selection ``probability`` (n,) in [0, 1] (None: clear).

        Points with probability 0 are darkened so the selection stands out;
        the tint grows with the probability (a soft highlight).
        """
        if self._full is None:
            return
        self.highlight_color = color
        self._last_highlight = (probability, color)
        self._full_stale = False
        polys = [(self._full, self._full_idx), (self._lod, self._lod_idx)]
        if self._lod is not None and self.showing_lod:
            # The artist sees the level-of-detail cloud now (show_highlight_now): tint it at once and
            # the full cloud (20x the points: ~50 ms of numpy per million) only when it is shown.
            polys = polys[1:]
            self._full_stale = True
        self._tint(polys, probability, color)
        self.request_render()

    def _tint(self, polys, probability, color) -> None:
        for poly, idx in polys:
            if poly is None:
                continue
            base = self._base_rgb[idx] if idx is not None else self._base_rgb
            arr = poly.point_data["rgb"]
            if probability is None or color is None:
                arr[:] = base
            else:
                p = np.asarray(probability, dtype=np.float32)
                p = p[idx] if idx is not None else p
                a = (0.9 * np.clip(p, 0, 1))[:, None]
                out = base.astype(np.float32) * (0.45 + 0.15 * a) * (1 - a) + hex_rgb(color) * a
                arr[:] = np.clip(out, 0, 255).astype(np.uint8)
            # In-place write: tell VTK the array changed, no new upload of the geometry.
            poly.GetPointData().GetArray("rgb").Modified()
            poly.Modified()

    def _show_lod(self, on: bool) -> None:
        if self._lod_actor is None or not self._cloud_visible:
            return
        if not on and getattr(self, "_full_stale", False):
            self._full_stale = False
            self._tint([(self._full, self._full_idx)], *self._last_highlight)
        self._full_actor.SetVisibility(not on)
        self._lod_actor.SetVisibility(on)

    def set_explained(self, groups: list[tuple[np.ndarray, str]]) -> None:
        """Tint the points each fitted primitive explains with its colour.

        A fitted surface lies among the noisy points it was fitted to, so half
        of them poke through it as speckles of the photo colours; tinted, they
        read as part of the surface.  ``groups``: ``(indices (k,), "#rrggbb")``.
        """
        if self._full is None:
            return
        base = self._scene_rgb
        if groups:
            base = base.copy()
            for idx, color in groups:
                idx = np.asarray(idx, dtype=np.int64)
                idx = idx[(idx >= 0) & (idx < len(base))]
                base[idx] = np.clip(0.3 * base[idx] + 0.7 * hex_rgb(color) * 0.85, 0, 255).astype(np.uint8)
        self._base_rgb = base
        self.set_highlight(*self._last_highlight)

    def show_highlight_now(self, probability=None, color=None) -> None:
        """Render the highlight at once: on the level-of-detail cloud when there is one
        (a fraction of the full render), then the full cloud when the artist pauses.

        With ``probability`` and ``color``, set that highlight first: the LOD cloud
        is switched on before, so only its points are tinted now (the pen-lift
        path; the full cloud is tinted when it is shown again).
        """
        if self._lod_actor is not None and self._cloud_visible:
            self._show_lod(True)
            self._refine_timer.start(700)
        if probability is not None or color is not None:
            self.set_highlight(probability, color)
        self._render_timer.stop()
        self.render_now()

    # ------------------------------------------------------------------ cameras

    def set_current_view(self, view) -> None:
        self._current_view = view
        self._update_cameras()
        self.request_render()

    def set_show_all_cameras(self, on: bool) -> None:
        self.show_all_cameras = bool(on)
        self._update_cameras()
        self.request_render()

    def _update_cameras(self) -> None:
        if self.scene is None:
            return
        cur = getattr(self, "_current_view", None)
        if self._cams_actor is None and self.scene.views:
            allc = pv.merge([frustum_lines(v, self._cam_scale * 0.6) for v in self.scene.views])
            self._cams_actor = self.plotter.add_mesh(
                allc,
                color=CAMERAS_COLOR,
                line_width=1,
                opacity=0.55,
                lighting=False,
                reset_camera=False,
                render=False,
                name="cameras",
                pickable=False,
            )
        if self._cams_actor is not None:
            self._cams_actor.SetVisibility(self.show_all_cameras)
        if cur is not None:
            self._frustum_actor = self.plotter.add_mesh(
                frustum_lines(cur, self._cam_scale),
                color=FRUSTUM_COLOR,
                line_width=2.5,
                lighting=False,
                reset_camera=False,
                render=False,
                name="frustum",
                pickable=False,
            )

    def _camera_set(self) -> None:
        # Tell pyvista the camera was placed, or its ``camera`` property resets it on first access.
        try:
            self.plotter.renderer.camera_set = True
        except AttributeError:
            pass

    def look_through(self, view) -> None:
        """Put the 3D camera at ``view``'s camera: centre, +z forward, -y up, its vertical field of view."""
        cam = self.plotter.renderer.GetActiveCamera()
        c = view.center
        dist = (
            max(float(np.linalg.norm(np.asarray(self.scene.points).mean(0) - c)), 1e-6)
            if self.scene is not None and len(self.scene.points)
            else 1.0
        )
        cam.SetPosition(*c)
        cam.SetFocalPoint(*(c + view.R[2] * dist))
        cam.SetViewUp(*(-view.R[1]))
        fy = view.camera.focal[1]
        # VTK's view angle is vertical (UseHorizontalViewAngle off), like fy and the height.
        cam.SetViewAngle(math.degrees(2 * math.atan(view.camera.height / (2 * fy))))
        # The principal point off the photo's centre: VTK's window centre shifts the frustum so
        # that the optical axis lands where it does in the photo (the photo's height fills the
        # view's; its width scales with it).
        w, h = view.camera.width, view.camera.height
        cx, cy = (float(c) for c in view.camera.principal_point)
        vw, vh = self.plotter.interactor.width(), self.plotter.interactor.height()
        ndc_x = 2 * (cx - w / 2) * (vh / h) / max(vw, 1)
        ndc_y = -(2 * cy / h - 1)
        cam.SetWindowCenter(-ndc_x, -ndc_y)
        self._camera_set()
        self.plotter.renderer.ResetCameraClippingRange()
        self.request_render()

    def standard_view(self, which: str, up, forward=None) -> None:
        """Blender's standard views of the cloud: ``"top"`` (looking down ``-up``), ``"front"``
        (looking along ``forward``) or ``"side"`` (from the right: looking along
        ``-(forward x up)``), framing the cloud's robust bounds.

        Parameters
        ----------
        up : (3,) float
            The scene's up, world frame (:func:`sketchfit.geometry.upaxis.scene_up`).
        forward : (3,) float, optional
            The front view's direction, made horizontal; default: the photos' mean viewing
            direction (the side they were taken from is the front).
        """
        if self.scene is None or not len(self.scene.points):
            return
        u = np.asarray(up, np.float64)
        u = u / np.linalg.norm(u)
        if forward is None and self.scene.views:
            forward = np.mean([v.R[2] for v in self.scene.views], axis=0)
        f = np.zeros(3) if forward is None else np.asarray(forward, np.float64)
        f = f - (f @ u) * u
        if np.linalg.norm(f) < 1e-6:  # the photos look straight down (or there are none)
            f = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
        f /= np.linalg.norm(f)
        right = np.cross(f, u)
        direction, view_up = {"top": (-u, f), "front": (f, u), "side": (-right, u)}[which]
        pts = np.asarray(self.scene.points)
        lo, hi = np.percentile(pts, 1, axis=0), np.percentile(pts, 99, axis=0)
        centre = (lo + hi) / 2
        cam = self.plotter.renderer.GetActiveCamera()
        cam.SetWindowCenter(0.0, 0.0)
        cam.SetPosition(*(centre - direction))
        cam.SetFocalPoint(*centre)
        cam.SetViewUp(*view_up)
        self.plotter.renderer.ResetCamera(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])
        self._camera_set()
        self.plotter.renderer.ResetCameraClippingRange()
        self.request_render()

    def reset_camera(self, view=None) -> None:
        """Frame the cloud (not the cameras), seen from ``view``'s side when given."""
        if self.scene is None or not len(self.scene.points):
            self.plotter.renderer.ResetCamera()
            self.request_render()
            return
        view = view if view is not None else getattr(self, "_current_view", None)
        pts = np.asarray(self.scene.points)
        # Robust bounds: a few outliers must not shrink the object to a dot.
        lo, hi = np.percentile(pts, 1, axis=0), np.percentile(pts, 99, axis=0)
        centre = (lo + hi) / 2
        cam = self.plotter.renderer.GetActiveCamera()  # pyvista's .camera property may render
        cam.SetWindowCenter(0.0, 0.0)  # (look_through may have shifted it)
        if view is not None:
            d = centre - view.center
            d /= max(np.linalg.norm(d), 1e-12)
            cam.SetPosition(*(centre - d))
            cam.SetFocalPoint(*centre)
            cam.SetViewUp(*(-view.R[1]))
            # A little to the side and above the photo's camera, so its frustum
            # does not stand between the artist and the object.
            cam.Azimuth(28)
            cam.Elevation(12)
            cam.OrthogonalizeViewUp()
        self.plotter.renderer.ResetCamera(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])
        cam.Zoom(1.3)
        self._camera_set()
        self.plotter.renderer.ResetCameraClippingRange()
        self.request_render()

    # ------------------------------------------------------------------ meshes

    def set_mesh(self, key, mesh, color: str, visible: bool = True) -> None:
        """Show (or replace) a fitted primitive's mesh, shaded in ``color``; None removes it."""
        old = self._mesh_actors.pop(key, None)
        if old is not None:
            self.plotter.remove_actor(old, render=False)
        if mesh is not None and len(getattr(mesh, "faces", ())):
            poly = trimesh_to_pv(mesh)
            actor = self.plotter.add_mesh(
                poly,
                color=color,
                smooth_shading=True,
                specular=0.3,
                specular_power=25,
                reset_camera=False,
                render=False,
                name=f"prim_{id(key)}",
            )
            self._in_front(actor)
            focus = getattr(self, "_focus", None)
            if focus is not None and key not in focus:
                actor.GetProperty().SetOpacity(self.GHOST_OPACITY)
            actor._sketchfit_visible = bool(visible)
            actor.SetVisibility(bool(visible) and self.show_primitives)
            self._mesh_actors[key] = actor
        self.request_render()

    @staticmethod
    def _in_front(actor) -> None:
        # A fitted surface lies on the points it was fitted to; VTK's default
        # coincident-topology offset pushes polygons *behind* points, so the
        # mesh would hide under its own cloud.  A negative offset brings it forward.
        m = actor.GetMapper()
        m.SetResolveCoincidentTopologyToPolygonOffset()
        m.SetRelativeCoincidentTopologyPolygonOffsetParameters(-2.0, -60.0)

    #: opacity of the meshes that are not in focus (see :meth:`set_focus`)
    GHOST_OPACITY = 0.3

    def set_focus(self, keys) -> None:
        """Draw only the meshes of ``keys`` opaque, the others as see-through ghosts (None: all opaque).

        While the artist works on a pen, its selection and its new fit lie among, and often inside
        or behind, the primitives fitted before (a post box's cap inside its body's mesh, a wall's
        points behind a column): opaque, those would hide them.
        """
        focus = None if keys is None else set(keys)
        self._focus = focus
        changed = False
        for key, actor in self._mesh_actors.items():
            want = 1.0 if focus is None or key in focus else self.GHOST_OPACITY
            prop = actor.GetProperty()
            if prop.GetOpacity() != want:
                prop.SetOpacity(want)
                changed = True
        if changed:
            self.request_render()

    def mesh_opacity(self, key) -> float | None:
        actor = self._mesh_actors.get(key)
        return None if actor is None else float(actor.GetProperty().GetOpacity())

    def clear_meshes(self) -> None:
        for key in list(self._mesh_actors):
            self.set_mesh(key, None, "#ffffff")

    def set_mesh_visible(self, key, visible: bool) -> None:
        actor = self._mesh_actors.get(key)
        if actor is not None:
            actor.SetVisibility(bool(visible) and self.show_primitives)
            actor._sketchfit_visible = bool(visible)
            self.request_render()

    def set_primitives_visible(self, on: bool) -> None:
        """Show or hide every primitive mesh (a view setting; each keeps its own visibility)."""
        self.show_primitives = bool(on)
        for actor in self._mesh_actors.values():
            actor.SetVisibility(self.show_primitives and getattr(actor, "_sketchfit_visible", True))
        self.request_render()

    def set_closed_mesh(self, mesh, visible: bool = True) -> None:
        if self._closed_actor is not None:
            self.plotter.remove_actor(self._closed_actor, render=False)
            self._closed_actor = None
        if mesh is not None and len(getattr(mesh, "faces", ())):
            poly = trimesh_to_pv(mesh)
            kw = dict(scalars="rgb", rgb=True) if "rgb" in poly.point_data else dict(color="#d9d4cc")
            self._closed_actor = self.plotter.add_mesh(
                poly, smooth_shading=True, reset_camera=False, render=False, name="closed", **kw
            )
            self._closed_actor.SetVisibility(bool(visible))
        self.request_render()

    def set_closed_visible(self, visible: bool) -> None:
        if self._closed_actor is not None:
            self._closed_actor.SetVisibility(bool(visible))
            self.request_render()

    def set_cloud_visible(self, visible: bool) -> None:
        self._cloud_visible = bool(visible)
        if self._full_actor is not None:
            if visible and getattr(self, "_full_stale", False):
                self._full_stale = False
                self._tint([(self._full, self._full_idx)], *self._last_highlight)
            self._full_actor.SetVisibility(bool(visible))
            if self._lod_actor is not None:
                self._lod_actor.SetVisibility(False)
            self.request_render()

    @property
    def mesh_keys(self) -> list:
        return list(self._mesh_actors)

    def grab_with(self, window):
        """``window`` grabbed as a QImage with this view's render composited in (Qt's grab
        leaves the OpenGL area blank); the full cloud, not the level of detail."""
        self._refine_timer.stop()
        self._refine()
        img = window.grab().toImage()
        try:
            shot = self.screenshot()
        except Exception:  # a screenshot without 3D is still useful
            return img
        from sketchfit.gui.canvas import qimage_from_rgb

        w = self.plotter.interactor
        pos = w.mapTo(window, w.rect().topLeft())
        q = qimage_from_rgb(np.ascontiguousarray(shot[:, :, :3]))
        p = QPainter(img)
        dpr = img.devicePixelRatio()
        p.drawImage(pos, q.scaled(int(w.width() * dpr), int(w.height() * dpr)))
        p.end()
        return img

    def screenshot(self) -> np.ndarray:
        """(h, w, 3) uint8 of the current 3D view (rendered now)."""
        self.render_now()
        return self.plotter.screenshot(return_img=True)
