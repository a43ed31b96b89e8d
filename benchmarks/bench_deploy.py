"""Deployment against the virtual cell in another process: how long each stage takes and how
closely the virtual cell's result follows the plan (film, tracking, valve time).

    PYTHONPATH=. python benchmarks/bench_deploy.py [--keep DIR]

Starts `spraystack virtual-cell` on sim_configs/virtual_panel.yaml (free ports; the CAN bus
served on 127.0.0.1, an ephemeral port), runs `deploy check --virtual` and `deploy dry-run`,
prints wall times, the dry-run comparison and the host's load average.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.test_deploy import VirtualCell, deploy, manifest, write_config  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", type=Path, help="work in this directory and keep it")
    args = ap.parse_args()
    tmp = args.keep or Path(tempfile.mkdtemp(prefix="bench_deploy_"))
    tmp.mkdir(parents=True, exist_ok=True)
    config = write_config(tmp)
    vc = VirtualCell(config, tmp / "virtual_cell")
    times = {}
    load_before = os.getloadavg()
    try:
        t0 = time.perf_counter()
        vc.start()
        times["virtual cell start"] = time.perf_counter() - t0
        can_bus = vc.request("endpoints")["can"]
        for stage in ("check", "dry-run"):
            t0 = time.perf_counter()
            r = deploy(config, stage)
            times[stage] = time.perf_counter() - t0
            if r.returncode != 0:
                print(r.stdout + r.stderr)
                return 1
        status = vc.request("status")
    finally:
        vc.stop()
    m = manifest(config)
    cmp = m["stages"]["dry-run"]["comparison"]
    for name, s in times.items():
        print(f"{name:20s} {s:6.1f} s")
    f = cmp["film_um"]
    print(f"film                 max |virtual - plan| {f['max_abs_difference']:.2f} µm, "
          f"mean {f['mean_difference']:+.2f} µm")  # fmt: skip
    t = cmp["tracking"]
    print(f"tracking             RMS {t['rms_following_error_rad'] * 1e3:.1f} mrad, max "
          f"{t['max_following_error_rad'] * 1e3:.1f} mrad")  # fmt: skip
    v = cmp["valve_open_s"]
    print(f"valve open           reported {v['reported']:.3f} s, planned {v['planned']:.3f} s")
    print(f"virtual cell         {status['steps']} plant steps, {status['late_steps']} late SYNCs")
    print(f"CAN bus              {can_bus['interface']}:{can_bus['channel']}")
    print(
        "load average         "
        + " / ".join(f"{x:.2f}" for x in load_before)
        + " at the start, "
        + " / ".join(f"{x:.2f}" for x in os.getloadavg())
        + " at the end (1 / 5 / 15 min)"
    )
    print(json.dumps({"seconds": times, "comparison": {k: cmp[k] for k in cmp if k != "lines"}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
