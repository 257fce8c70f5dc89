"""The photo canvas: one calibrated photo, zoomable, with the strokes drawn on it.

Input
-----
- mouse: left draws (or erases with the eraser tool), right erases, middle
  pans, left with Space held pans; the wheel zooms about the cursor;
- pen (``QTabletEvent``): pressure modulates the drawn width and is stored
  per point; the pen's eraser end erases;
- touch: one finger draws, two fingers pan and pinch-zoom together;
- palm rejection: while the pen is near the tablet (in proximity) or was used within the last
  :data:`PALM_REJECT_S`, a finger does not draw (the hand resting on the screen), and a touch
  stroke in progress when the pen comes down is dropped;
- touchpad pinch (``QNativeGestureEvent``) zooms.

Coordinates
-----------
Stroke points are image pixels in COLMAP's convention (x right, y down, the
top-left *corner* of the image is (0, 0)).  A QImage pixel ``(i, j)`` covers
``[i, i + 1) x [j, j + 1)`` in those coordinates, so the mapping from widget to
image is the plain affine ``(p - offset) / scale`` with no half-pixel shift.

The canvas never edits the session: it emits :attr:`PhotoCanvas.stroke_finished`
and :attr:`PhotoCanvas.erase_requested`; the window turns them into commands.
Strokes are smoothed for display only (Chaikin corner cutting); the session
keeps the points exactly as drawn.
"""

from __future__ import annotations

import math
import time

import numpy as np
from PySide6.QtCore import QEvent, QObject, QPointF, QRect, QRectF, QSize, Qt, Signal
from PySide6.QtGui import QColor, QImage, QPainter, QPainterPath, QPen, QPixmap, QPointingDevice, QTabletEvent
from PySide6.QtWidgets import QApplication, QSizePolicy, QWidget

BACKGROUND = QColor("#1f2023")  # dark neutral: photos read true against it
LIVE_OPACITY = 0.95
INK_OPACITY = 0.62
#: after the pen's last event (or its leaving the tablet's proximity), fingers draw again after this (s)
PALM_REJECT_S = 1.0


def chaikin(points: np.ndarray, iterations: int = 2) -> np.ndarray:
    """Chaikin corner cutting of an open polyline (display only).

    Parameters
    ----------
    points : (n, d) float
    iterations : int

    Returns
    -------
    (m, d) float
        The smoothed polyline; its end points are kept.
    """
    p = np.asarray(points, dtype=np.float64)
    for _ in range(iterations):
        if len(p) < 3:
            return p
        q = 0.75 * p[:-1] + 0.25 * p[1:]
        r = 0.25 * p[:-1] + 0.75 * p[1:]
        mid = np.empty((2 * len(q), p.shape[1]))
        mid[0::2], mid[1::2] = q, r
        p = np.vstack([p[:1], mid, p[-1:]])
    return p


def qimage_from_rgb(rgb: np.ndarray) -> QImage:
    """A deep-copied QImage of an (h, w, 3) uint8 RGB array."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    h, w = rgb.shape[:2]
    return QImage(rgb.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy()


def pressure_width(width: float, pressure: float | np.ndarray) -> float | np.ndarray:
    """Displayed width for pen ``pressure`` in [0, 1]: light touches stay visible."""
    return width * (0.25 + 0.75 * np.clip(pressure, 0.0, 1.0))


def _segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(m,) distances from ``points`` (m, 2) to the polyline segments a[k] -> b[k] (k, 2): the minimum over k."""
    ab = b - a
    L2 = np.maximum((ab**2).sum(1), 1e-12)
    t = np.clip(((points[:, None, :] - a[None]) * ab[None]).sum(-1) / L2[None], 0, 1)
    closest = a[None] + t[..., None] * ab[None]
    return np.sqrt(((points[:, None, :] - closest) ** 2).sum(-1)).min(1)


def strokes_hit(strokes: list[tuple[np.ndarray, float]], pts: np.ndarray, radius: float) -> list[int]:
    """Which strokes an eraser path touches.

    Parameters
    ----------
    strokes : list of (points (n, 2), width)
        Image pixels and brush widths.
    pts : (m, 2) float
        The eraser's path, image pixels.
    radius : float
        The eraser's radius, image pixels.

    Returns
    -------
    list of int
        Indices of the strokes whose line (not only its samples) comes within
        ``radius + width / 2`` of the eraser path.
    """
    pts = np.asarray(pts, float).reshape(-1, 2)
    hit = []
    for i, (sp, w) in enumerate(strokes):
        sp = np.asarray(sp, float).reshape(-1, 2)
        if len(sp) == 1:
            d = np.sqrt(((pts - sp[0]) ** 2).sum(1)).min()
        else:
            d = _segment_distance(pts, sp[:-1], sp[1:]).min()
        if d <= radius + w / 2:
            hit.append(i)
    return hit


class _ProximityWatch(QObject):
    """Tells the canvas when a pen enters or leaves the tablet's proximity.

    Qt sends those events to the application, not to a widget, so this filter watches the
    application's events (a child of the canvas: Qt drops the filter with it).
    """

    def __init__(self, canvas: PhotoCanvas):
        super().__init__(canvas)
        self.canvas = canvas
        app = QApplication.instance()
        if app is not None:
            app.installEventFilter(self)

    def eventFilter(self, obj, e) -> bool:
        t = e.type()
        if t == QEvent.Type.TabletEnterProximity:
            self.canvas.pen_proximity(True)
        elif t == QEvent.Type.TabletLeaveProximity:
            self.canvas.pen_proximity(False)
        return False


class PhotoCanvas(QWidget):
    """Shows one photo and its strokes; turns pointer input into stroke requests.

    Signals
    -------
    stroke_finished(points, pressure, width)
        ``points`` (n, 2) float image pixels, ``pressure`` (n,) or None,
        ``width`` the brush width in image pixels.
    erase_requested(points, radius)
        ``points`` (m, 2) image pixels the eraser passed over, ``radius`` in
        image pixels; strokes within reach should be erased (one command).
    stroke_moved()
        Emitted for every accepted move sample while drawing (benchmarks).
    view_changed()
        Zoom or pan changed.
    """

    stroke_finished = Signal(object, object, float)
    erase_requested = Signal(object, float)
    stroke_moved = Signal()
    view_changed = Signal()

    def __init__(self, parent: QWidget | None = None):
        super().__init__(parent)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        self.setMinimumSize(320, 240)
        self.setMouseTracking(True)
        self.setTabletTracking(True)
        self.setAttribute(Qt.WidgetAttribute.WA_AcceptTouchEvents, True)
        self.setAttribute(Qt.WidgetAttribute.WA_OpaquePaintEvent, True)
        # A native child window: the 3D view is a QOpenGLWidget, which makes Qt
        # compose the whole top-level window through OpenGL on every repaint
        # (~50 ms per pen sample with software GL).  Native, the canvas flushes
        # its own dirty rectangle (~2-4 ms).
        self.setAttribute(Qt.WidgetAttribute.WA_NativeWindow, True)
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        self.setCursor(Qt.CursorShape.CrossCursor)

        self.image_name = ""
        self.image_size = QSize(0, 0)  # the camera's size (image pixels)
        self._pixmap: QPixmap | None = None
        self._placeholder = False  # showing a blown-up thumbnail
        self.scale = 1.0  # widget px per image px
        self.offset = QPointF(0.0, 0.0)  # widget position of image (0, 0)
        self._fitted = True  # re-fit to the widget on resize

        self.tool = "pen"  # "pen" or "eraser"
        self.brush_width = 12.0  # image pixels
        self.pen_color = QColor("#e69f00")
        self._strokes: list[tuple[np.ndarray, np.ndarray | None, float, QColor]] = []
        self._ink: QPixmap | None = None  # committed strokes at widget resolution

        # In-progress interaction.
        self._mode: str | None = None  # "draw", "erase", "pan", "pinch"
        self._device = ""  # "mouse", "tablet", "touch"
        self._pts: list[tuple[float, float]] = []
        self._pressure: list[float] = []
        self._last_widget: QPointF | None = None
        self._space = False
        self._hover: QPointF | None = None
        self._pinch: tuple[QPointF, float] | None = None
        self._erase_preview: set[int] = set()
        self.message = ""  # drawn centred when there is no photo
        self.last_paint_s = 0.0
        # Palm rejection: when the pen was last seen, and whether it hovers over the tablet.
        self.clock = time.monotonic  # (tests put a fake clock here)
        self._pen_seen = -math.inf
        self._pen_near = False
        self.touches_rejected = 0
        self._proximity = _ProximityWatch(self)

    # ------------------------------------------------------------------ content

    def set_image(
        self,
        name: str,
        width: int,
        height: int,
        rgb: np.ndarray | None = None,
        placeholder: bool = False,
        keep_view: bool = False,
    ) -> None:
        """Show photo ``name`` (camera size ``width`` x ``height``); ``rgb`` may come later."""
        same = name == self.image_name and self.image_size == QSize(width, height)
        self.image_name = name
        self.image_size = QSize(int(width), int(height))
        self._pixmap = None if rgb is None else QPixmap.fromImage(qimage_from_rgb(rgb))
        self._placeholder = placeholder
        self.cancel_interaction()
        if not (same and keep_view) and not (same and not self._fitted):
            self.fit_to_view()
        self._ink = None
        self.update()

    def set_photo(self, name: str, rgb: np.ndarray) -> None:
        """The full-resolution photo for ``name`` arrived (ignored if another is shown)."""
        if name != self.image_name:
            return
        self._pixmap = QPixmap.fromImage(qimage_from_rgb(rgb))
        self._placeholder = False
        self.update()

    @property
    def has_photo(self) -> bool:
        return self._pixmap is not None and not self._placeholder

    def set_strokes(self, strokes: list[tuple[np.ndarray, np.ndarray | None, float, str]]) -> None:
        """The strokes to draw: ``(points (n, 2), pressure (n,) or None, width, "#rrggbb")``."""
        self._strokes = [
            (np.asarray(p, float), None if pr is None else np.asarray(pr, float), float(w), QColor(c))
            for p, pr, w, c in strokes
        ]
        self._erase_preview.clear()
        self._ink = None
        self.update()

    def set_pen(self, color: str | None = None, width: float | None = None, tool: str | None = None) -> None:
        if color is not None:
            self.pen_color = QColor(color)
        if width is not None:
            self.brush_width = float(max(1.0, width))
        if tool is not None:
            self.tool = tool
        self.update()

    # ------------------------------------------------------------------ view transform

    def image_from_widget(self, p: QPointF) -> tuple[float, float]:
        """Widget position -> image pixel (COLMAP: top-left corner is (0, 0))."""
        return ((p.x() - self.offset.x()) / self.scale, (p.y() - self.offset.y()) / self.scale)

    def widget_from_image(self, x: float, y: float) -> QPointF:
        return QPointF(self.offset.x() + x * self.scale, self.offset.y() + y * self.scale)

    def fit_to_view(self) -> None:
        """Show the whole photo, centred."""
        w, h = self.image_size.width(), self.image_size.height()
        if w <= 0 or h <= 0 or self.width() <= 0:
            return
        margin = 12
        s = min((self.width() - 2 * margin) / w, (self.height() - 2 * margin) / h)
        self.scale = max(s, 1e-3)
        self.offset = QPointF((self.width() - w * self.scale) / 2, (self.height() - h * self.scale) / 2)
        self._fitted = True
        self._ink = None
        self.update()
        self.view_changed.emit()

    def zoom_at(self, pos: QPointF, factor: float) -> None:
        """Zoom by ``factor`` keeping the image point under ``pos`` fixed."""
        new = float(np.clip(self.scale * factor, 0.02, 64.0))
        factor = new / self.scale
        self.offset = QPointF(
            pos.x() - (pos.x() - self.offset.x()) * factor, pos.y() - (pos.y() - self.offset.y()) * factor
        )
        self.scale = new
        self._fitted = False
        self._ink = None
        self.update()
        self.view_changed.emit()

    def pan_by(self, dx: float, dy: float) -> None:
        self.offset = QPointF(self.offset.x() + dx, self.offset.y() + dy)
        self._fitted = False
        self._ink = None
        self.update()
        self.view_changed.emit()

    def resizeEvent(self, event) -> None:
        if self._fitted:
            self.fit_to_view()
        self._ink = None
        super().resizeEvent(event)

    # ------------------------------------------------------------------ painting

    def _stroke_path(self, pts: np.ndarray) -> QPainterPath:
        path = QPainterPath()
        s, ox, oy = self.scale, self.offset.x(), self.offset.y()
        q = chaikin(pts) * s + (ox, oy)
        path.moveTo(q[0, 0], q[0, 1])
        if len(q) == 1:
            path.lineTo(q[0, 0] + 0.01, q[0, 1])
        for x, y in q[1:]:
            path.lineTo(x, y)
        return path

    def _paint_stroke(
        self, painter: QPainter, pts: np.ndarray, pressure: np.ndarray | None, width: float, color: QColor
    ) -> None:
        pen = QPen(color)
        pen.setCapStyle(Qt.PenCapStyle.RoundCap)
        pen.setJoinStyle(Qt.PenJoinStyle.RoundJoin)
        if pressure is None or len(pts) < 2:
            pen.setWidthF(max(1.5, width * self.scale))
            painter.setPen(pen)
            painter.drawPath(self._stroke_path(pts))
            return
        # Variable width: short segments of the smoothed line, each with its pressure.
        sm = chaikin(np.column_stack([pts, pressure]))
        q = sm[:, :2] * self.scale + (self.offset.x(), self.offset.y())
        widths = np.maximum(1.5, pressure_width(width, sm[:, 2]) * self.scale)
        for i in range(len(q) - 1):
            pen.setWidthF(float(0.5 * (widths[i] + widths[i + 1])))
            painter.setPen(pen)
            painter.drawLine(QPointF(*q[i]), QPointF(*q[i + 1]))

    def _render_ink(self) -> QPixmap:
        """Committed strokes, drawn opaque into a transparent layer (composited translucent)."""
        dpr = self.devicePixelRatioF()
        ink = QPixmap(self.size() * dpr)
        ink.setDevicePixelRatio(dpr)
        ink.fill(Qt.GlobalColor.transparent)
        p = QPainter(ink)
        p.setRenderHint(QPainter.RenderHint.Antialiasing)
        for i, (pts, pr, w, c) in enumerate(self._strokes):
            col = QColor(c)
            if i in self._erase_preview:
                col = QColor("#ffffff")
            self._paint_stroke(p, pts, pr, w, col)
        p.end()
        return ink

    def paintEvent(self, event) -> None:
        t0 = time.perf_counter()
        painter = QPainter(self)
        painter.fillRect(event.rect(), BACKGROUND)
        w, h = self.image_size.width(), self.image_size.height()
        target = QRectF(self.offset.x(), self.offset.y(), w * self.scale, h * self.scale)
        if self._pixmap is not None:
            # Nearest neighbour when zoomed in (pixels are the truth), smooth when reduced.
            painter.setRenderHint(QPainter.RenderHint.SmoothPixmapTransform, self.scale < 2.0)
            painter.drawPixmap(target, self._pixmap, QRectF(self._pixmap.rect()))
        elif w > 0:
            painter.fillRect(target, QColor("#2a2c30"))
        if w > 0:
            painter.setPen(QPen(QColor(0, 0, 0, 160), 1))
            painter.drawRect(target.adjusted(-0.5, -0.5, 0.5, 0.5))
        if self._strokes:
            if self._ink is None or self._ink.size() != self.size() * self.devicePixelRatioF():
                self._ink = self._render_ink()
            painter.setOpacity(INK_OPACITY)
            painter.drawPixmap(0, 0, self._ink)
            painter.setOpacity(1.0)
        painter.setRenderHint(QPainter.RenderHint.Antialiasing)
        if self._mode == "draw" and self._pts:
            painter.setOpacity(LIVE_OPACITY)
            pr = np.asarray(self._pressure) if self._device == "tablet" else None
            self._paint_stroke(painter, np.asarray(self._pts), pr, self.brush_width, self.pen_color)
            painter.setOpacity(1.0)
        if self._mode == "erase" and len(self._pts) > 0:
            col = QColor(255, 255, 255, 40)
            pen = QPen(col)
            pen.setWidthF(2 * self._eraser_radius() * self.scale)
            pen.setCapStyle(Qt.PenCapStyle.RoundCap)
            painter.setPen(pen)
            painter.drawPath(self._stroke_path(np.asarray(self._pts)))
        self._paint_cursor(painter)
        if self.message and (self._pixmap is None or w == 0):
            painter.setPen(QColor("#9aa0a6"))
            painter.drawText(self.rect(), Qt.AlignmentFlag.AlignCenter, self.message)
        painter.end()
        self.last_paint_s = time.perf_counter() - t0

    def _paint_cursor(self, painter: QPainter) -> None:
        if self._hover is None or self._mode in ("pan", "pinch") or self._space:
            return
        erasing = self.tool == "eraser" or self._mode == "erase"
        r = (self._eraser_radius() if erasing else self.brush_width / 2) * self.scale
        r = max(r, 2.0)
        painter.setBrush(Qt.BrushStyle.NoBrush)
        painter.setPen(QPen(QColor(0, 0, 0, 170), 2.5))
        painter.drawEllipse(self._hover, r, r)
        painter.setPen(QPen(QColor(255, 255, 255, 220) if erasing else self.pen_color, 1.2))
        painter.drawEllipse(self._hover, r, r)

    def _dirty_rect(self, a: QPointF, b: QPointF, extra: float = 0.0) -> QRect:
        r = max(self.brush_width, 2 * self._eraser_radius()) * self.scale / 2 + 4 + extra
        return QRectF(a, b).normalized().adjusted(-r, -r, r, r).toAlignedRect()

    # ------------------------------------------------------------------ strokes

    def _eraser_radius(self) -> float:
        return max(self.brush_width, 8.0 / max(self.scale, 1e-6))

    def _begin(self, mode: str, device: str, pos: QPointF, pressure: float = 1.0) -> None:
        self._mode, self._device = mode, device
        self._pts, self._pressure = [], []
        self._last_widget = pos
        if mode in ("draw", "erase"):
            self._add_sample(pos, pressure)

    def _add_sample(self, pos: QPointF, pressure: float = 1.0) -> None:
        x, y = self.image_from_widget(pos)
        if self._pts:
            # Skip samples closer than a third of a screen pixel: they add nothing.
            px, py = self._pts[-1]
            if math.hypot((x - px) * self.scale, (y - py) * self.scale) < 0.35:
                self._pressure[-1] = max(self._pressure[-1], pressure)
                return
        self._pts.append((x, y))
        self._pressure.append(float(np.clip(pressure, 0.0, 1.0)))
        if self._mode == "erase":
            self._update_erase_preview()
        self.stroke_moved.emit()

    def _move(self, pos: QPointF, pressure: float = 1.0) -> None:
        last = self._last_widget or pos
        if self._mode == "pan":
            self.pan_by(pos.x() - last.x(), pos.y() - last.y())
        elif self._mode in ("draw", "erase"):
            self._add_sample(pos, pressure)
            if self._mode == "erase":
                self.update()
            else:
                self.update(self._dirty_rect(last, pos))
        self._last_widget = pos
        self._hover = pos

    def _end(self) -> None:
        mode, pts = self._mode, np.asarray(self._pts, dtype=np.float64).reshape(-1, 2)
        pressure = np.asarray(self._pressure) if self._device == "tablet" else None
        self._mode, self._pts, self._pressure = None, [], []
        self._erase_preview.clear()
        self._ink = None if mode == "erase" else self._ink
        self.update()
        if mode == "draw" and len(pts) and self.image_name:
            self.stroke_finished.emit(pts, pressure, float(self.brush_width))
        elif mode == "erase" and len(pts) and self.image_name:
            self.erase_requested.emit(pts, float(self._eraser_radius()))

    def cancel_interaction(self) -> None:
        """Drop an in-progress stroke or gesture without emitting anything."""
        self._mode, self._pts, self._pressure, self._pinch = None, [], [], None
        self._erase_preview.clear()
        self.update()

    def strokes_hit(self, pts: np.ndarray, radius: float) -> list[int]:
        """Indices (into the shown strokes) that pass within ``radius`` of ``pts`` (image px)."""
        return strokes_hit([(sp, w) for sp, _, w, _ in self._strokes], pts, radius)

    def _update_erase_preview(self) -> None:
        if not self._pts:
            return
        new = set(self.strokes_hit(np.asarray(self._pts[-1:]), self._eraser_radius()))
        if not new <= self._erase_preview:
            self._erase_preview |= new
            self._ink = None

    # ------------------------------------------------------------------ mouse

    def _draw_mode(self) -> str:
        return "erase" if self.tool == "eraser" else "draw"

    def mousePressEvent(self, e) -> None:
        if self._mode is not None and self._device != "mouse":
            return  # a tablet/touch interaction is running; ignore synthesized mouse events
        pos = e.position()
        if e.button() == Qt.MouseButton.MiddleButton or (e.button() == Qt.MouseButton.LeftButton and self._space):
            self._begin("pan", "mouse", pos)
            self.setCursor(Qt.CursorShape.ClosedHandCursor)
        elif e.button() == Qt.MouseButton.LeftButton:
            self._begin(self._draw_mode(), "mouse", pos)
        elif e.button() == Qt.MouseButton.RightButton:
            self._begin("erase", "mouse", pos)
        e.accept()

    def mouseMoveEvent(self, e) -> None:
        pos = e.position()
        if self._mode is not None and self._device == "mouse":
            self._move(pos)
        elif self._mode is None:
            old = self._hover
            self._hover = pos
            self.update(self._dirty_rect(old or pos, pos, 4))
        e.accept()

    def mouseReleaseEvent(self, e) -> None:
        if self._mode is not None and self._device == "mouse":
            self._move(e.position())
            self._end()
            self.setCursor(Qt.CursorShape.OpenHandCursor if self._space else Qt.CursorShape.CrossCursor)
        e.accept()

    def leaveEvent(self, e) -> None:
        self._hover = None
        self.update()

    def wheelEvent(self, e) -> None:
        dy = e.angleDelta().y()
        if dy == 0 and not e.pixelDelta().isNull():
            d = e.pixelDelta()
            self.pan_by(d.x(), d.y())
        elif dy:
            self.zoom_at(e.position(), 1.0015**dy)
        e.accept()

    # ------------------------------------------------------------------ keyboard

    def keyPressEvent(self, e) -> None:
        if e.key() == Qt.Key.Key_Space and not e.isAutoRepeat():
            self._space = True
            self.setCursor(Qt.CursorShape.OpenHandCursor)
            e.accept()
            return
        super().keyPressEvent(e)

    def keyReleaseEvent(self, e) -> None:
        if e.key() == Qt.Key.Key_Space and not e.isAutoRepeat():
            self._space = False
            if self._mode == "pan" and self._device == "mouse":
                self._mode = None
            self.setCursor(Qt.CursorShape.CrossCursor)
            e.accept()
            return
        super().keyReleaseEvent(e)

    def focusOutEvent(self, e) -> None:
        self._space = False
        self.setCursor(Qt.CursorShape.CrossCursor)
        super().focusOutEvent(e)

    # ------------------------------------------------------------------ tablet, touch, gestures

    def pen_proximity(self, near: bool) -> None:
        """The pen entered (True) or left (False) the tablet's proximity."""
        self._pen_near = bool(near)
        self._pen_seen = self.clock()

    @property
    def palm_rejecting(self) -> bool:
        """True while a finger must not draw: the pen is near, or was used less than
        :data:`PALM_REJECT_S` ago."""
        return self._pen_near or self.clock() - self._pen_seen < PALM_REJECT_S

    def tabletEvent(self, e: QTabletEvent) -> None:
        pos, pressure = e.position(), float(e.pressure())
        eraser = e.pointerType() == QPointingDevice.PointerType.Eraser
        t = e.type()
        self._pen_seen = self.clock()
        if self._mode is not None and self._device == "touch":
            # The palm touched first: its stroke is not the artist's.
            self.cancel_interaction()
            self.touches_rejected += 1
        if t == QEvent.Type.TabletPress:
            if self._space or e.button() == Qt.MouseButton.MiddleButton:
                self._begin("pan", "tablet", pos)
            else:
                self._begin("erase" if eraser else self._draw_mode(), "tablet", pos, pressure)
        elif t == QEvent.Type.TabletMove:
            if self._mode is not None and self._device == "tablet":
                self._move(pos, pressure)
            else:
                old = self._hover
                self._hover = pos
                self.update(self._dirty_rect(old or pos, pos, 4))
        elif t == QEvent.Type.TabletRelease:
            if self._mode is not None and self._device == "tablet":
                self._end()
        # Accepted, so Qt does not synthesize a second, mouse, stroke from it.
        e.accept()

    def event(self, e) -> bool:
        t = e.type()
        if t in (QEvent.Type.TouchBegin, QEvent.Type.TouchUpdate, QEvent.Type.TouchEnd, QEvent.Type.TouchCancel):
            self._touch(e)
            return True
        if t == QEvent.Type.NativeGesture:
            if e.gestureType() == Qt.NativeGestureType.ZoomNativeGesture:
                self.zoom_at(e.position(), 1.0 + e.value())
                return True
        return super().event(e)

    def _touch(self, e) -> None:
        t = e.type()
        if t == QEvent.Type.TouchCancel:
            self.cancel_interaction()
            e.accept()
            return
        pts = [p for p in e.points() if p.state() != p.State.Released] if t != QEvent.Type.TouchEnd else []
        if len(pts) >= 2:
            a, b = pts[0].position(), pts[1].position()
            centre = QPointF((a.x() + b.x()) / 2, (a.y() + b.y()) / 2)
            dist = max(math.hypot(a.x() - b.x(), a.y() - b.y()), 1.0)
            if self._mode != "pinch":
                # A second finger turns the gesture into pan/zoom: drop the one-finger stroke.
                self._mode, self._device, self._pts, self._pressure = "pinch", "touch", [], []
                self._pinch = (centre, dist)
            else:
                c0, d0 = self._pinch
                self.pan_by(centre.x() - c0.x(), centre.y() - c0.y())
                self.zoom_at(centre, dist / d0)
                self._pinch = (centre, dist)
        elif len(pts) == 1 and self._mode != "pinch":
            pos = pts[0].position()
            if self._mode is None and self.palm_rejecting:
                if t == QEvent.Type.TouchBegin:
                    self.touches_rejected += 1
            elif self._mode is None:
                self._begin(self._draw_mode(), "touch", pos)
            elif self._device == "touch":
                self._move(pos)
        elif not pts:
            if self._mode is not None and self._device == "touch":
                if self._mode == "pinch":
                    self._mode, self._pinch = None, None
                else:
                    for p in e.points():
                        self._move(p.position())
                    self._end()
        e.accept()
