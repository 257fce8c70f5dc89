"""What the window says about kinds, fits and failures, in its own terms (pens by name).

The pipeline's reasons name the session's fields (``primitives[2]: group 3: ...``), which is
right for a session file but not in the window: its panels show pens by name, and a new fit has
no row yet.  :func:`fit_failure` rewrites a reason in those terms and adds what to do.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence

import numpy as np

from sketchfit.kinds import KIND_LABELS


def kind_label(kind: str) -> str:
    """``"Interpolate"`` for ``"interpolate"``: the kind's label without its aside."""
    return KIND_LABELS.get(kind, kind).split(" (")[0]


def describe_result(prim) -> tuple[str, bool]:
    """One line about a primitive's fit, and whether it failed."""
    r = prim.result
    if r is None:
        return "not fitted yet", False
    if not r.ok:
        return f"failed: {r.reason}", True
    p = r.params or {}
    bits = []
    if "radius" in p:
        bits.append(f"r = {float(p['radius']):.4g}")
    elif "radii" in p:
        bits.append("radii " + ", ".join(f"{float(x):.3g}" for x in np.ravel(p["radii"])))
    bits.append(f"{int(r.n_points):,} pts")
    if r.rms is not None and np.isfinite(r.rms):
        bits.append(f"rms {float(r.rms):.3g}")
    return " · ".join(bits), False


def fit_failure(
    kind: str, reason: str, groups: Sequence[int], pen_name: Callable[[int], str], advice: str = ""
) -> tuple[str, str, str]:
    """A failed fit in the window's terms: ``(head, text, advice)``.

    ``head`` names the kind and the pens ("Cylinder from pen 1"), ``text`` is the reason
    without the session's field names, ``advice`` what to do (the fitter's, or one chosen from
    the reason), said once: a reason that ends with the same advice is cut before it.
    """
    text = re.sub(r"^primitives\[\d+\]:\s*", "", str(reason))
    text = re.sub(r"\bgroup (-?\d+)\b", lambda m: pen_name(int(m.group(1))), text)
    pens = " and ".join(pen_name(g) for g in groups)
    head = f"{kind_label(kind)} from {pens}" if pens else kind_label(kind)
    if len(groups) == 1 and text.startswith(f"{pen_name(groups[0])}: "):
        text = text[len(pen_name(groups[0])) + 2 :]  # said in the head already
    if not advice:
        low = text.lower()
        if "too few selected points" in low or "selects no point" in low:
            advice = (
                "draw more strokes over the surface, or mark it on another photo "
                "(the frames strip shows which photos have strokes)"
            )
        elif "no strokes" in low:
            advice = "draw on the photos with this pen first"
        elif "second pen" in low:
            advice = "pick the other curve's pen in the 'with' box of the Primitives panel"
        else:
            advice = "adjust the strokes or try another kind in the Primitives panel, then press F"
    if advice:
        # The fitters' reasons end with the same advice (for the command line): say it once.
        k = text.lower().find(advice.lower().rstrip(".")[:40])
        if k > 0:
            text = text[:k].rstrip(" :;,-")
    return head, text, advice
