"""The side panels against a bare session (and a workspace without a scene), with no window.

Each panel subscribes to the events of what it shows: a change made in the session (or the
workspace) redraws it, with nobody calling ``refresh``.  Plain widgets: no VTK, no X server
needed (``QT_QPA_PLATFORM=offscreen`` when there is no display).
"""

from __future__ import annotations

import os

import numpy as np
import pytest

if not os.environ.get("DISPLAY"):
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("QT_API", "pyside6")
pytest.importorskip("PySide6")

from PySide6.QtCore import Qt

from sketchfit.app import SyncRunner, Workspace
from sketchfit.fitting.result import FitResult
from sketchfit.gui.panels import FrameStrip, GroupPanel, PrimitivePanel
from sketchfit.session import Session, Stroke


def _stroke(group: int, image: str = "a.jpg", dx: float = 0.0) -> Stroke:
    return Stroke(image, group, 5.0, np.array([[10.0 + dx, 10.0], [30.0 + dx, 12.0]]))


def _texts(lst) -> list[str]:
    return [lst.item(i).text() for i in range(lst.count())]


def test_group_panel_follows_the_session(qtbot):
    s = Session()
    panel = GroupPanel(session=s)
    qtbot.addWidget(panel)
    s.add_group("body")
    s.add_group("cap")
    qtbot.waitUntil(lambda: _texts(panel.list) == ["body", "cap"])
    s.rename_group(1, "lid")
    s.set_group_visible(0, False)
    qtbot.waitUntil(lambda: _texts(panel.list) == ["body", "lid"])
    assert panel.list.item(0).checkState() == Qt.CheckState.Unchecked
    s.add_stroke(_stroke(1))
    s.add_stroke(_stroke(1, "b.jpg"))
    qtbot.waitUntil(lambda: "2 strokes on 2 photo(s)" in panel.list.item(1).toolTip())
    s.undo()
    qtbot.waitUntil(lambda: "1 stroke on 1 photo(s)" in panel.list.item(1).toolTip())
    # One redraw for however many events one command brings, on the next event-loop turn.
    s.clear_group(1)
    assert panel.refresh_pending
    qtbot.waitUntil(lambda: not panel.refresh_pending)
    # A user's click is an intent (the window makes it a command), not a change of the session.
    with qtbot.waitSignal(panel.current_changed) as sig:
        panel.list.setCurrentRow(1)
    assert sig.args == [1]
    with qtbot.waitSignal(panel.rename_requested) as sig:
        panel.list.item(0).setText("base")
    assert sig.args == [0, "base"] and s.groups[0].name == "body"


def test_primitive_panel_follows_the_session_and_the_workspace(qtbot):
    ws = Workspace(SyncRunner())  # no scene: the session and the fit states only
    s = ws.session
    panel = PrimitivePanel(session=s, workspace=ws)
    qtbot.addWidget(panel)
    s.add_group("body")
    s.add_group("edge")
    s.add_stroke(_stroke(0))
    i = s.add_primitive("cylinder", [0])
    qtbot.waitUntil(lambda: panel.list.count() == 1)
    assert "not fitted yet" in panel.list.item(0).text()
    assert [panel.second.itemText(k) for k in range(panel.second.count())] == ["body", "edge"]
    r = FitResult("cylinder", True, params={"radius": 0.25}, n_points=1234, rms=0.004)
    ws.records.record(r, s.strokes_of_group(0))
    s.set_primitive_result(i, r)
    qtbot.waitUntil(lambda: "r = 0.25 · 1,234 pts" in panel.list.item(0).text())
    # Stale after a new stroke of its pen; fitting while the workspace says so.
    s.add_stroke(_stroke(0, dx=40.0))
    qtbot.waitUntil(lambda: "(strokes changed: Re-fit)" in panel.list.item(0).text())
    ws.fitting.add(0)
    ws.events.emit("fit_state_changed")
    qtbot.waitUntil(lambda: "fitting…" in panel.list.item(0).text())
    ws.fitting.clear()
    ws.events.emit("fit_state_changed")
    s.set_primitive_result(i, FitResult.failure("cylinder", "too few selected points (3, need 10)"))
    qtbot.waitUntil(lambda: "failed: too few" in panel.list.item(0).text())
    # The 'with' box offers another pen than the current one.
    ws.set_current_group(0)
    qtbot.waitUntil(lambda: panel.second.currentData() == 1)
    ws.set_current_group(1)
    qtbot.waitUntil(lambda: panel.second.currentData() == 0)
    s.delete_primitive(0)
    qtbot.waitUntil(lambda: panel.list.count() == 0)
    # A row selected before the list is redrawn is selected once it is.
    s.undo()
    panel.select(0)
    qtbot.waitUntil(lambda: panel.list.count() == 1 and panel.current == 0)


def test_frame_strip_marks_the_photos_with_strokes(qtbot):
    ws = Workspace(SyncRunner())
    s = ws.session
    strip = FrameStrip(session=s, workspace=ws)
    qtbot.addWidget(strip)
    strip.set_frames(["a.jpg", "b.jpg", "c.jpg"])
    s.add_group("body", color="#ff0000")
    s.add_group("cap", color="#00ff00")
    s.add_stroke(_stroke(0, "b.jpg"))
    s.add_stroke(_stroke(1, "b.jpg"))
    s.add_stroke(_stroke(1, "c.jpg"))
    assert strip._marks == {"b.jpg": ["#ff0000", "#00ff00"], "c.jpg": ["#00ff00"]}
    s.set_group_color(1, "#0000ff")
    assert strip._marks["c.jpg"] == ["#0000ff"]
    s.undo()
    s.undo()
    assert strip._marks == {"b.jpg": ["#ff0000", "#00ff00"]}
    # The current photo follows the workspace's; the user's choice comes out as a signal.
    ws.events.emit("frame_changed", index=2)
    assert strip.current == 2
    with qtbot.waitSignal(strip.frame_changed) as sig:
        strip.list.setCurrentRow(0)
    assert sig.args == [0]
