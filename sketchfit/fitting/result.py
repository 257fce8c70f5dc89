"""The result of fitting one primitive.

A fit never returns NaNs silently: on degenerate input it returns a falsy
:class:`FitResult` whose ``reason`` says what was wrong (too few points,
collinear points, not an ellipsoid, ...), in the spirit of scikit-image's
estimators.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


@dataclass
class FitResult:
    """One fitted primitive.

    Attributes
    ----------
    kind : str
        A key of :data:`sketchfit.kinds.KINDS` (``"ellipsoid"``, ``"cylinder"``, ...).
    ok : bool
        False when the fit failed; ``reason`` then says why and ``mesh`` is None.
    reason : str
        Why the fit failed (empty on success).
    params : dict
        Parameters in the ``report.json`` vocabulary of FORMATS.md, in scene
        units and the world frame (e.g. cylinder ``point``, ``axis``,
        ``radius``, ``extent``).  Values may be numpy arrays; use
        :meth:`report_params` for JSON.
    n_points : int
        Number of points the fit used.
    rms : float
        RMS orthogonal distance of the points to the fitted surface (curve
        kinds: to their curves), scene units.
    mesh : trimesh.Trimesh or None
        The trimmed triangle mesh, with outward vertex normals.
    extra : dict
        Anything else worth keeping (inlier mask, iterations, ...); not in the report.
    """

    kind: str
    ok: bool
    reason: str = ""
    params: dict = field(default_factory=dict)
    n_points: int = 0
    rms: float = float("nan")
    mesh: Any = None
    extra: dict = field(default_factory=dict)

    def __bool__(self) -> bool:
        return bool(self.ok)

    @classmethod
    def failure(cls, kind: str, reason: str, n_points: int = 0) -> FitResult:
        return cls(kind=kind, ok=False, reason=reason, n_points=int(n_points))

    def report_params(self) -> dict:
        return _jsonable(self.params)

    def to_report(self) -> dict:
        """The FitResult as one ``report.json`` primitive entry (without index/groups)."""
        out = {
            "kind": self.kind,
            "n_points": int(self.n_points),
            "rms": None if not np.isfinite(self.rms) else float(self.rms),
            "params": self.report_params(),
        }
        if not self.ok:
            out["error"] = self.reason
        return out
