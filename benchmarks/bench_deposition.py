"""Time the overlap/speed optimiser and the stripe fit (targets: milliseconds).

Run: .venv/bin/python benchmarks/bench_deposition.py [--json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from stack.deposition import fit_stripe, model_from_name, optimise_overlap, read_stripe_csv

ROOT = Path(__file__).resolve().parents[1]


def best_of(func, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        func()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = []
    for name in ("parabolic", "beta", "gaussian", "elliptical"):
        model = model_from_name(name, 0.06)
        result = optimise_overlap(model)
        seconds = best_of(lambda m=model: optimise_overlap(m), args.repeats)
        rows.append(
            {
                "case": f"optimise_overlap[{name}]",
                "ms": seconds * 1e3,
                "evaluations": result.evaluations,
                "overlap_mm": result.overlap_m * 1e3,
                "speed_mm_s": result.speed_m_s * 1e3,
            }
        )
    measurement = read_stripe_csv(ROOT / "examples" / "stripe_synthetic.csv", 0.3)
    seconds = best_of(lambda: fit_stripe(measurement, "beta"), args.repeats)
    rows.append({"case": "fit_stripe[beta, 41 points]", "ms": seconds * 1e3})
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    for row in rows:
        extra = "".join(
            f"  {k}={v:.1f}" if isinstance(v, float) else f"  {k}={v}"
            for k, v in row.items()
            if k not in ("case", "ms")
        )
        print(f"{row['case']:<32} {row['ms']:8.2f} ms{extra}")


if __name__ == "__main__":
    main()
