"""Selection quality on one synthetic scene with ground truth (skipped without sketchfit.synth)."""

from __future__ import annotations

import numpy as np
import pytest

synth = pytest.importorskip("sketchfit.synth")


@pytest.fixture(scope="module")
def postbox(tmp_path_factory):
    out = tmp_path_factory.mktemp("postbox")
    try:
        synth.make_scene("postbox", out, seed=0, scale=0.5)
    except TypeError:
        synth.make_scene("postbox", out, seed=0)
    return out


@pytest.mark.slow
def test_postbox_groups(postbox):
    from sketchfit.scene import load_scene
    from sketchfit.selection import SelectionContext, select_group
    from sketchfit.selection.cli import auto_mode, read_strokes

    scene = load_scene(postbox)
    labels = np.load(postbox / "truth" / "labels.npy")
    strokes, kinds = read_strokes(postbox / "session.json")
    ctx = SelectionContext(scene)
    ours_tp = plain_tp = 0
    for g in sorted({s.group for s in strokes}):
        sts = [s for s in strokes if s.group == g]
        r = select_group(ctx, sts, mode=auto_mode(kinds.get(g)), estimate_normals=False)
        assert r, r.reason
        prec = (labels[r.mask] == g).mean()
        plain = select_group(ctx, sts, mode="tube", visibility=False, estimate_normals=False)
        assert prec >= 0.95, (g, prec)
        ours_tp += int((labels[r.mask] == g).sum())
        plain_tp += int((labels[plain.mask] == g).sum())
    # Region + visibility recovers more of the surfaces than the paper's tube.
    assert ours_tp > 1.3 * plain_tp, (ours_tp, plain_tp)
