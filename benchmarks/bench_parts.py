"""The part corpus (stack.surface.corpus) through `spraystack paths`: per part the patches,
strokes, film at the 200 gauge points, area share of the painted surface in tolerance,
transfer efficiency (film on the painted surface ÷ film sprayed) and seconds.

Run: .venv/bin/python benchmarks/bench_parts.py [--parts sharp_panel tray ...] [--json]
     .venv/bin/python benchmarks/bench_parts.py --no-flags    (issue 21's five kinds)
Targets (issue 14): >= 95 % of 200 points in 50 ± 10 µm on sharp_panel, crease, tray;
>= 90 % on perforated, bracket, assembly; no gauge point below 25 µm.
Issue 21 (--no-flags: no config, no units, as `spraystack paths FILE`): on_edge, truck,
inch_block, crease and perforated each >= 95 % of the painted area in tolerance, with the
units and spray sides chosen in one line each.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

from stack.jobs.paths import plan_paths
from stack.scenario import PathsScenario, parse_scenario
from stack.surface.corpus import CORPUS_NAMES, NO_FLAG_KINDS, write_corpus


def bench(part, subdivide: bool | None = None, no_flags: bool = False) -> dict:
    cfg = parse_scenario({} if no_flags else part.config, part.name, model=PathsScenario)
    if subdivide is not None:  # as --subdivide / --no-subdivide would
        cfg = cfg.model_copy(
            update={"workpiece": cfg.workpiece.model_copy(update={"subdivide": subdivide})}
        )
    t0 = time.perf_counter()
    try:
        result = plan_paths(cfg, part=part.path, units=None if no_flags else part.units)
    except Exception as exc:  # a refusal is a result here: print it
        return {"part": part.name, "error": f"{type(exc).__name__}: {exc}"[:160]}
    wall = time.perf_counter() - t0
    c = result.coating
    area = c.area
    s = c.samples
    return {
        "part": part.name,
        "bar": part.min_in_tolerance,
        "patches": len(result.patches),
        "strokes": len(result.strokes),
        "within_tolerance_200": s.within_tolerance_fraction,
        "film_200_um": {"mean": s.mean, "min": s.min, "max": s.max, "std": s.std},
        "area": area.to_json(),
        "transfer_efficiency": c.transfer_efficiency,
        "sprayed_ml": c.sprayed_ml,
        "seconds": round(wall, 2),
        "spray_length_m": result.spray_length_m,
        "units_line": result.summary()["units_line"],
        "sides_line": result.summary()["sides_line"],
        "painted_area_m2": area.area_m2,
        "notes": result.summary()["notes"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--parts", nargs="+", choices=CORPUS_NAMES, help="default: all")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--notes", action="store_true", help="print each part's notes")
    parser.add_argument("--subdivide", action="store_true", help="as `paths --subdivide`")
    parser.add_argument(
        "--no-flags", action="store_true", help="no config, no units (issue 21's five kinds)"
    )
    args = parser.parse_args()
    parts = args.parts or list(NO_FLAG_KINDS if args.no_flags else CORPUS_NAMES)
    with tempfile.TemporaryDirectory() as tmp:
        rows = [
            bench(p, True if args.subdivide else None, args.no_flags)
            for p in write_corpus(tmp, parts)
        ]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(
        "| part | patches | strokes | 200 pts in tol (bar) | 200 pts mean/min/max/std µm "
        "| area in tol | area min/max µm | TE | s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['part']} | refused: {r['error']} |")
            continue
        f, a = r["film_200_um"], r["area"]
        print(
            f"| {r['part']} | {r['patches']} | {r['strokes']} | "
            f"{100 * r['within_tolerance_200']:.1f} % ({100 * r['bar']:.0f}) | "
            f"{f['mean']:.1f} / {f['min']:.1f} / {f['max']:.1f} / {f['std']:.2f} | "
            f"{100 * a['in_tolerance_area_fraction']:.1f} % | "
            f"{a['min_um']:.1f} / {a['max_um']:.1f} | {100 * r['transfer_efficiency']:.0f} % | "
            f"{r['seconds']:.1f} |"
        )
        print(f"|   | units: {r['units_line']} |")
        print(f"|   | spray sides: {r['sides_line']} |")
        if args.notes:
            for note in r["notes"]:
                print(f"|   | note: {note} |")


if __name__ == "__main__":
    main()
