"""Selection quality on synthetic scenes with ground truth (issue 3 targets; skipped without sketchfit.synth).

Targets asserted (not weakened): precision >= 0.95 and recall >= 0.6 for every
whole-surface group drawn in 2+ views (recall over every cloud point of the
surface, seen from the marked views or not); curve groups: precision >= the
paper's tube; a one-view scribble on a surface that hides another: precision >= 0.95.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

synth = pytest.importorskip("sketchfit.synth")

WHOLE = ("plane", "cylinder", "ellipsoid")


def _scene(tmp_path_factory, name, scale):
    out = tmp_path_factory.mktemp(name)
    synth.make_scene(name, out, seed=0, scale=scale)
    return out


@pytest.fixture(scope="module")
def portico(tmp_path_factory):
    return _scene(tmp_path_factory, "portico", 0.5)


@pytest.fixture(scope="module")
def ramp(tmp_path_factory):
    return _scene(tmp_path_factory, "ramp", 0.5)


def _load(folder):
    from sketchfit.scene import load_scene
    from sketchfit.selection import SelectionContext
    from sketchfit.selection.cli import read_strokes

    scene = load_scene(folder)
    labels = np.load(folder / "truth" / "labels.npy")
    truth = json.loads((folder / "truth" / "truth.json").read_text())
    label_of = {}
    for p in truth["primitives"]:
        for g in p.get("groups") or [p.get("group")]:
            label_of[int(g)] = int(p["label"])
    strokes, kinds = read_strokes(folder / "session.json")
    return SelectionContext(scene), labels, label_of, strokes, kinds


def _refine(kind):
    """select_group's refinement arguments for a whole-surface kind: its fitter, distance and region of interest."""
    from sketchfit.kinds import refine_args

    return refine_args(kind)


def _pr(mask, labels, lab):
    sel = labels[mask]
    return float((sel == lab).mean()) if len(sel) else 0.0, float((sel == lab).sum() / max(1, (labels == lab).sum()))


@pytest.mark.slow
def test_portico_whole_surface_targets(portico):
    from sketchfit.selection import select_group

    ctx, labels, label_of, strokes, kinds = _load(portico)
    groups = sorted({s.group for s in strokes})
    assert len(groups) == 4
    for g in groups:
        sts = [s for s in strokes if s.group == g]
        kind = kinds[g]
        assert kind in WHOLE
        r = select_group(ctx, sts, mode="region", estimate_normals=False, **_refine(kind))
        assert r and r.refinement.get("ok"), r.reason
        prec, rec = _pr(r.mask, labels, label_of[g])
        assert prec >= 0.95, (g, kind, prec)
        if len({s.image for s in sts}) >= 2:
            assert rec >= 0.6, (g, kind, rec)
        # The soft output: selected points are at or above the threshold's probability.
        p_t = np.exp(
            r.threshold
            - np.log(np.exp(r.log_score[np.isfinite(r.log_score)] - r.log_score.max()).sum())
            - r.log_score.max()
        )
        assert np.all(r.probability[r.mask] >= np.float32(p_t) * (1 - 1e-5))
        assert np.all(r.probability[~r.mask] < np.float32(p_t))
    # refine=False is the plain region selection (no fit).
    sts = [s for s in strokes if s.group == 3]
    plain = select_group(ctx, sts, mode="region", refine=False, estimate_normals=False, **_refine("plane"))
    assert (
        not plain.refinement
        and plain.n_selected
        < select_group(ctx, sts, mode="region", estimate_normals=False, **_refine("plane")).n_selected
    )


@pytest.mark.slow
def test_portico_single_view_scribble_on_occluding_column(portico):
    """One view's scribble on a column that hides the wall: the column, not the wall behind it."""
    from sketchfit.selection import select_group

    ctx, labels, label_of, strokes, kinds = _load(portico)
    for g in (0, 1, 2):
        sts = [s for s in strokes if s.group == g]
        first = sts[0].image
        one = [s for s in sts if s.image == first]
        plain = select_group(ctx, one, mode="tube", visibility=False, estimate_normals=False)
        for kw in (dict(mode="tube"), dict(mode="region"), dict(mode="region", **_refine("cylinder"))):
            r = select_group(ctx, one, estimate_normals=False, **kw)
            assert r, (g, kw, r.reason)
            prec, _ = _pr(r.mask, labels, label_of[g])
            assert prec >= 0.95, (g, kw, prec)
        # The paper's tube sees through the column onto the wall behind it.
        assert (labels[plain.mask] == label_of[3]).sum() > 0


@pytest.mark.slow
def test_ramp_curve_groups_not_worse_than_paper(ramp):
    from sketchfit.selection import select_group

    ctx, labels, label_of, strokes, kinds = _load(ramp)
    for g in sorted({s.group for s in strokes}):
        sts = [s for s in strokes if s.group == g]
        assert kinds[g] not in WHOLE
        paper = select_group(ctx, sts, mode="tube", visibility=False, estimate_normals=False)
        ours = select_group(ctx, sts, mode="tube", estimate_normals=False)
        assert ours and paper
        p_ours, _ = _pr(ours.mask, labels, label_of[g])
        p_paper, _ = _pr(paper.mask, labels, label_of[g])
        assert p_ours >= p_paper, (g, p_ours, p_paper)
