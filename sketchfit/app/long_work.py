"""The workspace's long jobs: closure, export, textured export, photos to a scene, and their bookkeeping.

:class:`LongWork` is a part of :class:`~sketchfit.app.workspace.Workspace` (a mixin: it uses the
workspace's runner, scene, session, events and status, declared on it for the type checker): the
jobs that show a progress bar and Cancel, and what is running.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from sketchfit.app import jobs
from sketchfit.app.runner import Handle
from sketchfit.errors import Cancelled, InputError

if TYPE_CHECKING:
    from sketchfit.app.events import WorkspaceEvents
    from sketchfit.app.live_selection import LiveSelection
    from sketchfit.app.runner import Runner
    from sketchfit.closure import ClosureResult
    from sketchfit.scene import Scene
    from sketchfit.session import Session

__all__ = ["LongWork"]


def _reason(e: BaseException) -> str:
    return str(e) if isinstance(e, (InputError, OSError)) else f"{type(e).__name__}: {e}"


class LongWork:
    """Closure, export and MVS jobs of a workspace, and the running-work state (see the module)."""

    if TYPE_CHECKING:
        # The workspace's state and methods this mixin uses (set and defined by Workspace).
        runner: Runner
        events: WorkspaceEvents
        session: Session
        scene: Scene | None
        scene_path: Path | None
        selection: LiveSelection
        closed_result: ClosureResult | None
        closure_depth: int
        densify_resolution: int | None
        densify_neighbours: int | None
        tasks: dict[str, Handle | None]
        running: dict[str, tuple[str, bool]]

        def status(self, text: str, ms: int = 5000) -> None: ...

        def error(self, title: str, text: str) -> None: ...

        def install(
            self,
            scene_path,
            session_path,
            scene,
            session: Session | None = None,
            error=None,
            keep_session: bool = False,
        ) -> None: ...

    # ================================================================== closure, export

    def _set_closed(self, result) -> None:
        self.closed_result = result
        self.events.emit("closed_changed", result=result)

    def close_mesh(self) -> Handle | None:
        """The closure of the fitted primitives, with progress and Cancel."""
        if self.scene is None or "close" in self.tasks:
            return None
        results = [p.result for p in self.session.primitives if p.result is not None and p.result.ok]
        if not results:
            self.status("Fit at least one primitive before closing", 5000)
            return None
        return self._start_long(
            "close", "Closing", jobs.close, self.scene, results, self.closure_depth, on_result=self._on_closed
        )

    def _on_closed(self, res) -> None:
        if isinstance(res, Cancelled):
            self.status("Closure cancelled", 5000)
            self.events.emit("closure_done", result=None)
            return
        if isinstance(res, BaseException) or not getattr(res, "ok", False):
            reason = getattr(res, "reason", None) or str(res)
            self.status(f"Closure failed: {reason}", 10000)
            self.error("Closure failed", reason)
            self.events.emit("closure_done", result=None)
            return
        self._set_closed(res)
        m = res.mesh
        self.status(f"Closed mesh: {len(m.vertices):,} vertices, {len(m.faces):,} faces", 8000)
        self.events.emit("closure_done", result=res)

    def export_to(self, out_dir) -> Handle | None:
        """Write the FORMATS.md files (primitive meshes, closed.ply, report.json) into ``out_dir``."""
        if self.scene is None:
            return None
        self._set_running("export", "Exporting…")
        task = self.runner.submit(
            "export",
            jobs.export,
            Path(out_dir),
            jobs.snapshot(self.session),
            [p.result for p in self.session.primitives],
            self.closed_result,
            self.scene,
            heavy=True,
        )

        def finished(d) -> None:
            self.status(f"Exported to {d}", 8000)
            self.events.emit("export_done", text=str(d))

        def failed(e, tb) -> None:
            self.error("Export failed", str(e))
            self.events.emit("export_done", text="")

        task.finished.connect(finished)
        task.failed.connect(failed)
        task.done.connect(lambda: self._set_running("export", None))
        return task

    def export_textured_to(self, path) -> Handle | None:
        """Bake the closed mesh's texture from the photos and write ``path`` (.glb / .obj), with
        progress and Cancel; the files appear only when all of them are complete."""
        if self.scene is None or self.closed_result is None or "texture" in self.tasks:
            return None
        path = Path(path)
        return self._start_long(
            "texture",
            "Baking the texture",
            jobs.export_textured,
            path,
            self.closed_result.mesh,
            self.scene,
            on_result=self._files_written("Texture export", path),
        )

    def _files_written(self, what: str, path: Path):
        """The end of a file export: ``export_done`` with ``path`` (or "" after a failure, said)."""

        def done(res) -> None:
            if isinstance(res, BaseException):
                self._long_failed(what, res)
                self.events.emit("export_done", text="")
                return
            self.status(f"Exported {', '.join(p.name for p in res)} to {path.parent}", 8000)
            self.events.emit("export_done", text=str(path))

        return done

    def export_usd_to(self, path) -> Handle | None:
        """File > Export USD: a USD stage of the fits, the closed mesh (with a texture baked from
        the photos, when there is a closed mesh) and the cameras, with progress and Cancel."""
        if self.scene is None or "usd" in self.tasks:
            return None
        path = Path(path)
        mesh = self.closed_result.mesh if self.closed_result is not None else None
        results = [p.result for p in self.session.primitives]
        done = self._files_written("USD export", path)
        return self._start_long(
            "usd", "Exporting USD", jobs.export_usd, path, self.scene, results, mesh, on_result=done
        )

    # ================================================================== another cloud

    def open_cloud(self, cloud_path) -> Handle | None:
        """File > Open Point Cloud: the current scene's cameras with the cloud of ``cloud_path``
        (PLY, LAS, LAZ, E57), read in the background with progress and Cancel, as ``--cloud FILE``
        reads it; the photos, the session and its undo history stay, the primitives are refitted
        on the new cloud.  On failure or Cancel the scene stays as it was."""
        if self.scene is None or self.scene_path is None:
            self.error("No scene", "Open a scene first (Ctrl+O), then a point cloud for its cameras.")
            return None
        if "cloud" in self.tasks:
            return None
        scene_path, cloud_path = self.scene_path, Path(cloud_path)
        return self._start_long(
            "cloud",
            "Loading the cloud",
            jobs.load_cloud,
            scene_path,
            cloud_path,
            on_result=lambda r: self._on_cloud(scene_path, cloud_path, r),
        )

    def _on_cloud(self, scene_path: Path, cloud_path: Path, res) -> None:
        if isinstance(res, BaseException):
            self._long_failed("Loading the cloud", res)
            self.events.emit("cloud_done", text="")
            return
        if self.scene_path != scene_path:
            self.status(f"{cloud_path.name} was read for {scene_path.name}, which is no longer open", 8000)
            self.events.emit("cloud_done", text="")
            return
        self.install(scene_path, None, res, keep_session=True)
        self.status(f"Cloud: {len(res.points):,} points from {cloud_path}", 8000)
        self.events.emit("cloud_done", text=str(cloud_path))

    # ================================================================== photos to a scene

    def reconstruct(self, photos_dir, out_dir) -> Handle | None:
        """Structure from motion (progress, Cancel); ``reconstruct_done`` names the new scene."""
        if "reconstruct" in self.tasks:
            return None
        photos_dir, out_dir = Path(photos_dir), Path(out_dir)
        return self._start_long(
            "reconstruct",
            "Reconstructing",
            jobs.reconstruct,
            photos_dir,
            out_dir,
            on_result=lambda r: self._on_reconstructed(out_dir, r),
        )

    def _on_reconstructed(self, out_dir: Path, res) -> None:
        if isinstance(res, BaseException):
            self._long_failed("Reconstruction", res)
            self.events.emit("reconstruct_done", text="")
            return
        left = len(getattr(res, "left_out", {}) or {})
        self.status(
            f"Reconstructed {out_dir}: {len(res.registered)} photos registered"
            + (f", {left} left out" if left else "")
            + f", {res.n_points:,} points",
            8000,
        )
        self.events.emit("reconstruct_done", text=str(res.scene))

    def _scene_dir(self) -> Path | None:
        if self.scene_path is not None and self.scene_path.is_dir():
            return self.scene_path
        return Path(self.scene.root) if self.scene is not None else None

    def densify(self) -> Handle | None:
        """Dense stereo on the current scene's folder; on success the scene is loaded again (the
        dense cloud is the loader's first choice) keeping the session; on failure or Cancel the
        current scene stays as it was."""
        if self.scene is None or "densify" in self.tasks:
            return None
        scene_dir = self._scene_dir()
        assert scene_dir is not None  # (the scene's own folder at least)
        return self._start_long(
            "densify",
            "Densifying",
            jobs.densify,
            scene_dir,
            self.densify_resolution,
            self.densify_neighbours,
            on_result=lambda r: self._on_densified(scene_dir, r),
        )

    def _on_densified(self, scene_dir: Path, res) -> None:
        if isinstance(res, BaseException):
            self._long_failed("Densification", res)
            self.events.emit("densify_done", result=None)
            return
        result, scene = res
        current = self._scene_dir()
        if current is None or Path(current).resolve() != Path(scene_dir).resolve():
            # Another scene was opened meanwhile: the dense cloud is on disk for next time.
            self.status(f"Wrote {result.path} ({result.n_points:,} points)", 8000)
        else:
            self.install(self.scene_path, None, scene, keep_session=True)
            self.status(f"Dense cloud: {result.n_points:,} points ({result.path})", 8000)
        self.events.emit("densify_done", result=result)

    # ================================================================== running work

    def _start_long(self, key: str, label: str, fn, *args, on_result) -> Handle:
        """Run ``fn(*args, progress=...)`` with progress and Cancel; ``on_result(value or exception)``."""
        self.tasks[key] = None  # taken before submit: a synchronous runner finishes inside it
        self._set_running(key, f"{label}…", progress=True)

        def done() -> None:
            self.tasks.pop(key, None)
            self._set_running(key, None)

        task = self.runner.submit(key, fn, *args, with_progress=True, heavy=True)
        if key in self.tasks:
            self.tasks[key] = task
        task.progress_changed.connect(lambda f, m: self._progress(key, label, f, m))
        task.finished.connect(on_result)
        task.failed.connect(lambda e, tb: on_result(e))
        task.done.connect(done)
        return task

    def _progress(self, key: str, label: str, fraction: float, message: str) -> None:
        """A long job's progress: its line in :meth:`running_text` becomes ``label: message``
        (one line), replacing the job's previous one."""
        message = " ".join(str(message).split())
        if key in self.running:
            self.running[key] = (f"{label}: {message}" if message else f"{label}…", True)
        self.events.emit("progress", value=fraction, text=message, label=label)

    def _long_failed(self, what: str, e: BaseException) -> str:
        """Report why ``what`` stopped: a status message, and an error unless cancelled."""
        if isinstance(e, Cancelled):
            self.status(f"{what} cancelled", 5000)
            return "cancelled"
        reason = _reason(e)
        self.status(f"{what} failed: {reason}", 10000)
        self.error(f"{what} failed", reason)
        return reason

    def _set_running(self, key: str, text: str | None, progress: bool = False) -> None:
        if text is None:
            self.running.pop(key, None)
        else:
            self.running[key] = (text, progress)
        self._running_changed()

    def _running_changed(self) -> None:
        self.events.emit("running_changed")

    def running_text(self) -> str:
        """What is running, one entry per job (a long job's with its latest progress message)."""
        texts = [t for t, _ in self.running.values()]
        if self.selection.selector.busy or self.selection.previewer.busy:
            texts.append("Selecting…")
        return "   ".join(texts)

    @property
    def show_progress(self) -> bool:
        """A job with a progress bar and Cancel is running."""
        return any(p for _, p in self.running.values())

    @property
    def busy(self) -> bool:
        return bool(self.running) or self.selection.busy

    def cancel_work(self) -> None:
        """Cancel the long jobs (they stop at their next checkpoint)."""
        for t in list(self.tasks.values()):
            if t is not None:
                t.cancel()
