"""The kinds registry (sketchfit.kinds) is the one list of primitive kinds, their params and selection modes."""

from __future__ import annotations

import inspect
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sketchfit import kinds
from sketchfit.errors import InputError
from sketchfit.kinds import KINDS

# FORMATS.md section 2, `primitives[].kind`: the contract's kinds, by family and group count.
FORMATS_SURFACE_KINDS = ("ellipsoid", "cylinder", "plane", "sphere", "cone", "torus", "box")
FORMATS_CURVE_KINDS = ("interpolate", "extrude")
IMPLEMENTED = ("ellipsoid", "cylinder", "plane", "sphere", "cone", "torus", "box", "interpolate", "extrude")
FORMATS_MD = Path(__file__).resolve().parents[2] / "shared" / "FORMATS.md"


def test_the_contract_s_kinds_are_registered_with_their_group_counts():
    assert tuple(KINDS) == IMPLEMENTED
    for name, k in KINDS.items():
        assert k.name == name
        if name in FORMATS_SURFACE_KINDS:
            assert (k.family, k.n_groups, k.selection_mode) == ("surface", 1, "region")
        else:
            assert name in FORMATS_CURVE_KINDS
            assert (k.family, k.n_groups, k.selection_mode) == ("curve", 2, "tube")
        assert k.label and len(k.roles) == k.n_groups


@pytest.mark.skipif(not FORMATS_MD.exists(), reason="the shared FORMATS.md is not beside the checkout")
def test_the_copy_of_the_contract_above_is_the_contract():
    text = FORMATS_MD.read_text("utf-8")
    section = text[text.index("## 2.") : text.index("## 3.")]
    surf = section[section.index("whole-surface kinds, one group") : section.index("curve kinds, two groups")]
    curve = section[section.index("curve kinds, two groups") : section.index("primitives[].params")]
    assert tuple(re.findall(r"`(\w+)`", surf)) == FORMATS_SURFACE_KINDS
    assert tuple(re.findall(r"`(\w+)` \(", curve)) == FORMATS_CURVE_KINDS


def test_every_old_name_is_a_view_of_the_registry():
    import sketchfit.fitting as fitting
    import sketchfit.session as session
    import sketchfit.session.model as model

    assert fitting.WHOLE_SURFACE_KINDS is kinds.WHOLE_SURFACE_KINDS == IMPLEMENTED[:-2]
    assert fitting.CURVE_KINDS is kinds.CURVE_KINDS == ("interpolate", "extrude")
    assert fitting.KIND_GROUPS is kinds.KIND_GROUPS
    assert session.PRIMITIVE_KINDS is model.PRIMITIVE_KINDS is kinds.KIND_GROUPS
    assert session.GROUP_ROLES is kinds.GROUP_ROLES
    assert dict(kinds.KIND_GROUPS) == {n: k.n_groups for n, k in KINDS.items()}
    assert dict(kinds.KIND_LABELS)["extrude"] == "Extrude (profile, path)"
    with pytest.raises(TypeError):
        kinds.KIND_GROUPS["pyramid"] = 1  # views, not lists to patch


def test_kind_errors_and_group_errors_list_the_registry():
    from sketchfit.session.model import groups_error, kind_error

    assert kind_error("pyramid") == f'unknown primitive kind "pyramid"; expected one of {", ".join(sorted(KINDS))}'
    for name, k in KINDS.items():
        assert kind_error(name) is None
        assert groups_error(name, list(range(k.n_groups))) is None
        assert groups_error(name, list(range(k.n_groups + 1))) is not None


def test_the_params_schema_is_each_fitter_s_keywords():
    from sketchfit.fitting import parameter_names
    from sketchfit.fitting.gtm import GTM_PARAMS

    for name, k in KINDS.items():
        sig = inspect.signature(k.fitter)
        if k.whole_surface:
            kw = tuple(n for n, p in sig.parameters.items() if p.kind == p.KEYWORD_ONLY)
            assert k.param_names("fit") == kw, name
        else:
            assert set(k.param_names("fit")) == set(GTM_PARAMS) | {"n_across"}, name
            assert k.param_names("pipeline") == ("trace",)
        assert parameter_names(name) == list(k.param_names("fit"))
        assert k.mesher is None or callable(k.mesher)
        # The distance functions are being added to the fitters: a callable once there, None until then.
        assert k.distance is None or callable(k.distance)


def _doc(params, kind="cylinder"):
    other = {"cylinder": "extrude", "extrude": "cylinder"}[kind]
    prims = [{"kind": "cylinder", "groups": [0]}, {"kind": "extrude", "groups": [1, 2]}]
    prims = prims if kind == "cylinder" else prims[::-1]
    prims[0]["params"] = params
    assert prims[1]["kind"] == other
    return {
        "format": "sketchfit-session",
        "version": 1,
        "strokes": [{"image": "a.jpg", "group": g, "width": 5.0, "points": [[1.0, 2.0]]} for g in range(3)],
        "primitives": prims,
    }


@pytest.mark.parametrize(
    "kind, params, fragment",
    [
        ("cylinder", {"resolution": "64"}, 'expected an integer from 8 to 1024 for a cylinder, got "64"'),
        ("cylinder", {"resolution": 4}, "got 4"),
        ("cylinder", {"resolution": 64.5}, "integer"),
        ("cylinder", {"resolution": 10**9}, "to 1024"),
        ("cylinder", {"elliptic": 1}, "expected true or false"),
        ("cylinder", {"loss": "l3"}, '"soft_l1"'),
        ("cylinder", {"f_scale": 0}, "a number > 0"),
        ("cylinder", {"seed": -1}, ">= 0"),
        ("extrude", {"outlier_fraction": 1.0}, "in [0, 1)"),
        ("extrude", {"trace": "no"}, "true or false"),
        ("extrude", {"n_latent": True}, "an integer"),
        ("extrude", {"init": None}, '"auto", "pca", "graph"'),
    ],
)
def test_a_bad_known_param_is_refused_at_load_naming_the_field(tmp_path, kind, params, fragment):
    from sketchfit.session import load_session

    path = tmp_path / "session.json"
    path.write_text(json.dumps(_doc(params, kind)), "utf-8")
    with pytest.raises(InputError) as err:
        load_session(path)
    key = next(iter(params))
    assert err.value.field == f"primitives[0].params.{key}"
    assert str(err.value).startswith(f"{path}: primitives[0].params.{key}: ")
    assert fragment in err.value.message, err.value.message


def test_good_params_and_unknown_keys_load_and_round_trip():
    from sketchfit.session import session_from_dict, session_to_dict

    good = {"resolution": 64.0, "f_scale": None, "loss": "huber", "seed": 3, "prior": {"kept": [1, 2]}}
    s = session_from_dict(_doc(good))
    assert s.primitives[0].params == good
    assert session_to_dict(s)["primitives"][0]["params"] == good
    curves = {"rng": None, "n_across": 12, "trace": False, "outlier_fraction": 0.0, "degree": 5}
    assert session_from_dict(_doc(curves, "extrude")).primitives[0].params == curves
    ell = {"prior_precision": [[1.0] * 6] * 6, "sigma": 4}
    assert kinds.params_error("ellipsoid", ell) is None
    assert kinds.params_error("ellipsoid", {"prior_precision": [1.0] * 5})[0] == "prior_precision"


def test_the_model_checks_params_too():
    from sketchfit.session import Primitive, Session

    with pytest.raises(InputError) as err:
        Primitive("plane", [0], params={"outline": "round"})
    assert err.value.field == "params.outline" and '"concave", "convex"' in err.value.message
    s = Session()
    with pytest.raises(InputError):
        s.add_primitive("cylinder", [0], params={"resolution": np.float64(2.0)})
    assert len(s.primitives) == 0


def _prims(*specs):
    from sketchfit.session import Primitive, Session

    return Session(primitives=[Primitive(k, g) for k, g in specs])


@pytest.mark.parametrize(
    "specs, group, mode, refine",
    [
        ((), 0, "region", None),  # no primitive uses it yet
        ((("cylinder", [0]),), 0, "region", "cylinder"),
        ((("extrude", [0, 1]),), 1, "tube", None),
        ((("cylinder", [0]), ("interpolate", [0, 1])), 0, "tube", None),  # shared: surface first
        ((("interpolate", [1, 0]), ("plane", [0])), 0, "tube", None),  # shared: curve first
        ((("plane", [0]), ("ellipsoid", [0])), 0, "region", "plane"),
        ((("extrude", [1, 2]),), 0, "region", None),  # others' groups only
    ],
)
def test_one_selection_mode_rule(specs, group, mode, refine, monkeypatch):
    import sketchfit.selection
    from sketchfit.app import jobs
    from sketchfit.pipeline import select_for_group, selection_mode_for

    session = _prims(*specs)
    used = [p.kind for p in session.primitives if group in p.groups]
    assert kinds.group_kinds(session.primitives, group) == used
    assert kinds.selection_mode(used) == mode
    assert kinds.refine_kind(used) == refine
    assert selection_mode_for(session, group) == mode
    assert jobs.selection_mode(session, group) == mode  # the GUI's live selection: the same rule
    # The pipeline refines against refine_kind's kind, given its functions (refine_args).
    seen = {}
    monkeypatch.setattr(sketchfit.selection, "select_group", lambda scene, strokes, **kw: seen.update(kw))
    select_for_group(None, session, group)
    assert seen["mode"] == mode
    assert {k: seen[k] for k in ("kind", "fit", "distance", "roi")} == kinds.refine_args(refine)


def test_each_surface_kind_names_how_its_selection_is_refined():
    from sketchfit.fitting import cylinder, ellipsoid

    assert [n for n, k in KINDS.items() if k.refinement is not None] == list(kinds.WHOLE_SURFACE_KINDS)
    assert KINDS["cylinder"].roi is cylinder.region_of_interest
    assert KINDS["ellipsoid"].roi is ellipsoid.region_of_interest
    assert KINDS["plane"].roi is None and KINDS["extrude"].roi is None  # the plane: the whole cloud
    assert dict(KINDS["plane"].refinement.fit_options) == {"outline": "convex"}
    assert KINDS["ellipsoid"].refinement.refit and not KINDS["cylinder"].refinement.refit
    assert (KINDS["plane"].refinement.veto, KINDS["cylinder"].refinement.veto) == (None, 4.0)
    args = kinds.refine_args("cylinder")
    assert args == {
        "kind": "cylinder",
        "fit": cylinder.fit_cylinder,
        "distance": cylinder.distance,
        "roi": cylinder.region_of_interest,
    }
    assert kinds.refine_args(None) == dict.fromkeys(("kind", "fit", "distance", "roi"))
    with pytest.raises(KeyError, match="unknown primitive kind"):
        kinds.refine_args("pyramid")


def test_the_select_command_uses_the_rule(tmp_path, monkeypatch, capsys):
    import sketchfit.selection.select as select_mod
    from sketchfit.cli import main
    from sketchfit.scene.colmap import write_colmap_text
    from tests.conftest import make_views

    rng = np.random.default_rng(0)
    write_colmap_text(
        tmp_path / "scene" / "sparse" / "0",
        make_views(rng, ["PINHOLE"], 2),
        rng.normal(size=(50, 3)),
        np.zeros((50, 3), np.uint8),
    )
    doc = {
        "format": "sketchfit-session",
        "version": 1,
        "strokes": [
            {"image": "img_000.png", "group": g, "width": 10.0, "points": [[100.0, 100.0], [120.0, 110.0]]}
            for g in (0, 1, 2)
        ],
        "primitives": [{"kind": "cylinder", "groups": [0]}, {"kind": "interpolate", "groups": [0, 1]}],
    }
    (tmp_path / "session.json").write_text(json.dumps(doc))
    seen = {}

    class Nothing:
        reason = "recorded"

        def __bool__(self):
            return False

    def fake_select_group(scene, strokes, **kw):
        seen.update(kw)
        return Nothing()

    monkeypatch.setattr(select_mod, "select_group", fake_select_group)
    for group, mode, kind in ((0, "tube", None), (2, "region", None)):
        seen.clear()
        code = main(
            [
                "select",
                str(tmp_path / "scene"),
                str(tmp_path / "session.json"),
                "--group",
                str(group),
                "--out",
                str(tmp_path / f"g{group}.ply"),
            ]
        )
        assert code == 2 and "selects no point (recorded)" in capsys.readouterr().err
        assert (seen["mode"], seen["kind"]) == (mode, kind)


def test_fit_errors_name_the_primitive_s_params_key():
    from sketchfit.pipeline import _param_field

    assert _param_field("primitives[2]", "primitives[].params.loss") == "primitives[2].params.loss"
    assert _param_field("primitives[2]", "params.n_latent") == "primitives[2].params.n_latent"
    assert _param_field("primitives[2]", None) == "primitives[2]"


def test_the_registry_and_the_session_import_no_fitter():
    code = (
        "import sys, sketchfit.kinds; a = sorted(m for m in sys.modules if m.startswith(('sketchfit.', 'numpy')));"
        "import sketchfit.session; b = sorted(m for m in sys.modules if m.startswith('sketchfit.fitting'));"
        "print(a, b)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "['sketchfit.errors', 'sketchfit.kinds'] []"
