"""The film prediction against an independent brute-force reference with no reach cut-off.

For each curved part (corpus crease, sharp_panel, assembly; demo hood and compound) the plan's
own gun program is replayed by `stack.surface.coating.predict_thickness` and by
`tests/film_reference.py` (every gun sample against every point), both without occlusion,
at the plan's 5000 area points, its 200 gauge points and every painted vertex.
Bar (issue 21): |mean difference| ≤ 0.2 µm, max |difference| ≤ 1 µm, transfer efficiency
within 0.5 points. Also times the plan's coating stage (with occlusion, as `paths` runs it).

Run: .venv/bin/python benchmarks/bench_coating.py [--parts crease hood ...] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the reference

from film_reference import reference_film_um  # noqa: E402
from stack.config import PathsConfig, parse_config  # noqa: E402

from stack.jobs.paths import plan_paths  # noqa: E402
from stack.surface.coating import predict_thickness  # noqa: E402
from stack.surface.corpus import write_corpus  # noqa: E402
from stack.surface.raster import program_from_strokes  # noqa: E402

CORPUS = ("crease", "sharp_panel", "assembly")
DEMO = ("hood", "compound")


def _plan(name: str, folder: str):
    if name in DEMO:
        return plan_paths(PathsConfig(), part=f"demo:{name}")
    (part,) = write_corpus(folder, (name,))
    return plan_paths(parse_config(part.config, PathsConfig, name), part=part.path)


def bench(name: str, folder: str) -> dict:
    result = _plan(name, folder)
    c, wp = result.coating, result.workpiece
    program = program_from_strokes(result.strokes)
    points = np.vstack([c.area_points, c.sample_points, wp.mesh.vertices[c.vertex_ids]])
    normals = np.vstack([c.area_normals, c.sample_normals, wp.vertex_normals[c.vertex_ids]])
    t0 = time.perf_counter()
    ours = predict_thickness(result.model, program, points, normals)
    ours_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ref = reference_film_um(result.model, program, points, normals)
    ref_s = time.perf_counter() - t0
    diff = ours - ref
    n_area = len(c.area_points)
    sprayed = result.model.flow_um_m2_s() * program.spray_time_s
    te_ours = ours[:n_area].mean() * c.area.area_m2 / sprayed
    te_ref = ref[:n_area].mean() * c.area.area_m2 / sprayed
    return {
        "part": name,
        "points": int(len(points)),
        "gun_samples": int(len(program.sub_samples()[0])),
        "mean_diff_um": float(diff.mean()),
        "max_abs_diff_um": float(np.abs(diff).max()),
        "te_ours_pct": 100 * te_ours,
        "te_reference_pct": 100 * te_ref,
        "te_diff_points": 100 * (te_ours - te_ref),
        "area_min_ours_um": float(ours[:n_area].min()),
        "area_min_reference_um": float(ref[:n_area].min()),
        "predict_s": round(ours_s, 3),
        "reference_s": round(ref_s, 3),
        "plan_coating_stage_s": round(result.seconds["coating"], 3),
        "ok": bool(
            abs(diff.mean()) <= 0.2 and np.abs(diff).max() <= 1.0 and abs(te_ours - te_ref) <= 0.005
        ),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--parts", nargs="+", default=[*CORPUS, *DEMO])
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        rows = [bench(p, folder) for p in args.parts]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    for r in rows:
        print(
            f"{r['part']:<12} {r['points']:6d} pts × {r['gun_samples']:5d} samples | "
            f"diff mean {r['mean_diff_um']:+.3f} max |{r['max_abs_diff_um']:.3f}| µm | TE "
            f"{r['te_ours_pct']:.2f} % vs {r['te_reference_pct']:.2f} % "
            f"({r['te_diff_points']:+.2f} pts) | area min {r['area_min_ours_um']:.1f} vs "
            f"{r['area_min_reference_um']:.1f} µm | predict {r['predict_s']:.2f} s, reference "
            f"{r['reference_s']:.1f} s, plan coating stage {r['plan_coating_stage_s']:.2f} s | "
            f"{'ok' if r['ok'] else 'FAIL'}"
        )


if __name__ == "__main__":
    main()
