"""Synthetic scene generation: time, images, cloud size and folder size per scene.

    python3 benchmarks/bench_synth.py [--quick] [--scenes postbox,ramp]

Each scene's wall and CPU time are printed with a ratio against a reference
measured in the same run: ray casting one 800 x 600 view (480k rays) of an
icosphere with the same Embree path (``RayCaster.cast``), i.e. "how many raw
view-casts a scene costs".  Nothing is gated on time.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from sketchfit.synth import SCENES, make_scene


def reference_cast() -> tuple[float, float]:
    import trimesh

    from sketchfit.synth.primitives import Surface
    from sketchfit.synth.render import RayCaster, camera_rig, pixel_centres

    sphere = trimesh.creation.icosphere(5)
    caster = RayCaster([Surface("sphere", sphere, 0)])
    view = camera_rig(np.random.default_rng(0), [0, 0, 0], 4.0, 0.0, (0.0, 0.0), 1, 800, 600, 700)[0]
    origin, dirs = view.rays(pixel_centres(800, 600))
    caster.cast(origin, dirs)  # warm-up (BVH build)
    t, c = time.perf_counter(), time.process_time()
    caster.cast(origin, dirs)
    return time.perf_counter() - t, time.process_time() - c


def folder_size(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="scale 0.4, 8 views")
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    kw = dict(scale=0.4, n_views=8) if args.quick else {}
    ref_wall, ref_cpu = reference_cast()
    print(f"reference: one 800x600 view cast (480k rays): wall {ref_wall:.3f} s, cpu {ref_cpu:.3f} s")
    print(
        f"{'scene':<9} {'wall s':>7} {'x ref':>6} {'cpu s':>7} {'x ref':>6} {'views':>5} {'size':>9} "
        f"{'points':>8} {'sparse':>6} {'strokes':>7} {'MB':>6}"
    )
    import json

    with tempfile.TemporaryDirectory() as tmp:
        for name in args.scenes.split(","):
            out = Path(tmp) / name
            t, c = time.perf_counter(), time.process_time()
            make_scene(name, out, seed=args.seed, **kw)
            wall, cpu = time.perf_counter() - t, time.process_time() - c
            truth = json.loads((out / "truth" / "truth.json").read_text())
            sz = truth["sizes"]
            n_strokes = len(json.loads((out / "session.json").read_text())["strokes"])
            print(
                f"{name:<9} {wall:7.2f} {wall / ref_wall:6.0f} {cpu:7.2f} {cpu / ref_cpu:6.0f} {sz['views']:5d} "
                f"{sz['width']:>4}x{sz['height']:<4} {sz['points']:8d} {sz['sparse_points']:6d} {n_strokes:7d} "
                f"{folder_size(out) / 1e6:6.2f}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
