"""`spraystack run [CONFIG.yaml]`: plan and execute on the simulated cell (commissioning)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from stack.errors import Exit


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", type=Path, nargs="?", help="cell YAML (default: the demo hood cell)")
    p.add_argument("--out", type=Path, default=Path("out/run"), help="output directory")
    p.add_argument("--trajectory", type=Path, help="execute this trajectory instead of planning")
    p.add_argument("--realtime", action="store_true", help="pace cycles by the wall clock")
    p.add_argument(
        "--approach", action="store_true", help="move slowly to the first sample if not there"
    )
    p.add_argument("--no-replay", action="store_true", help="skip the Meshcat HTML replay")
    p.add_argument("--json", action="store_true", help="print run.json to stdout")


def run(args: argparse.Namespace) -> int:
    from stack.cli.plan import load_cell
    from stack.jobs.run import commission

    cfg = load_cell(args.config)
    result = commission(
        cfg,
        args.out,
        trajectory=args.trajectory,
        realtime=args.realtime,
        approach=True if args.approach else None,
        replay=not args.no_replay,
        progress=not args.json,
    )
    r = result.report
    ex = r["executor"]
    for fault in r["faults"][1 if r["stop_reason"] else 0 :]:  # the first is the stop reason
        print(f"spraystack run: fault: {fault}", file=sys.stderr)
    drives_on = "drives still enabled after the run" in r["faults"]  # only if asked to disable
    if ex["final_valve_open"] or drives_on:
        left = [
            w
            for w, bad in (
                ("the spray valve is not confirmed closed", ex["final_valve_open"]),
                ("the drives are still enabled", drives_on),
            )
            if bad
        ]
        print(f"spraystack run: WARNING: {' and '.join(left)}; check the cell", file=sys.stderr)
    if args.json:
        print(json.dumps(r))
    else:
        why = r["stop_reason"] or "; ".join(r["faults"])
        state = "completed" if r["completed"] else f"SAFE STOP: {why}"
        sim, plan = r["thickness_um"]["simulated"], r["thickness_um"]["planned"]
        worst = max(r["max_following_error_rad"].values())
        print(f"run           {state}")
        print(
            f"cycles        {r['cycles']} at {r['control_period_s'] * 1e3:.0f} ms, "
            f"{r['cycle_time_s']:.1f} s of {r['planned_cycle_time_s']:.1f} s planned, "
            f"real-time factor {r['real_time_factor']:.1f}"
        )
        print(f"tracking      max following error {worst * 1e3:.3f} mrad")
        v = r["valve_on_time_s"]
        print(
            f"valve         planned {v['planned']:.2f} s, commanded {v['commanded']:.2f} s, "
            f"reported open {v['reported']:.2f} s"
        )
        print(
            f"film (sim)    mean {sim['mean']:.1f}  min {sim['min']:.1f}  max {sim['max']:.1f} µm,"
            f" {100 * sim['within_tolerance_fraction']:.1f} % in tolerance"
        )
        print(
            f"film (plan)   mean {plan['mean']:.1f}  min {plan['min']:.1f}  max {plan['max']:.1f}"
            f" µm, {100 * plan['within_tolerance_fraction']:.1f} % in tolerance"
        )
        print(f"wrote         {args.out}/ ({', '.join(r['files'])})")
    for w in run_warnings(r, cfg, result.out, args.trajectory):  # last, so they are seen
        print(f"spraystack run: WARNING: {w}", file=sys.stderr)
    return int(Exit.of_program(result.summary))


def run_warnings(r: dict, cfg, out: Path, trajectory: Path | None) -> list[str]:
    """The plan's warnings again (a run of a flawed plan must not look clean), then the
    simulated film against the paint spec."""
    from stack.jobs.limits import MIN_IN_TOLERANCE_PERCENT
    from stack.jobs.plan import plan_warnings

    out_lines = []
    report_path = out / "plan" / "report.json"
    if trajectory is not None and Path(trajectory).is_dir():
        report_path = Path(trajectory) / "report.json"
    if report_path.is_file():
        try:
            plan = json.loads(report_path.read_text())
            out_lines += [f"plan: {w}" for w in plan_warnings(plan, cfg, MIN_IN_TOLERANCE_PERCENT)]
        except (ValueError, KeyError, TypeError):
            out_lines.append(f"plan: cannot read {report_path} to repeat its warnings")
    sim = (r.get("thickness_um") or {}).get("simulated")  # none without a film model
    share = 100 * sim["within_tolerance_fraction"] if sim else 100.0
    if share < MIN_IN_TOLERANCE_PERCENT:
        q, tol = cfg.paint.target_um, cfg.paint.tolerance_um
        out_lines.append(
            f"film (simulated): only {share:.1f} % of {sim['samples']} points within {q:g} ± "
            f"{tol:g} µm (mean {sim['mean']:.1f}, min {sim['min']:.1f}, max {sim['max']:.1f} µm)"
        )
    return out_lines
