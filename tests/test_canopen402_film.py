"""The demo hood on CAN: ``spraystack run sim_configs/hood_can.yaml`` (simulated CiA 402
drives moving the Drake arm over the virtual bus) lays the same film as the ``drake-sim``
run of the same trajectory, within 1 µm per vertex; its bus trace reads back."""

from __future__ import annotations

from pathlib import Path

import can
import numpy as np
import pytest

from stack.cli.plan import load_cell
from stack.jobs.run import commission
from stack.sim.backend import DrakeSimBackend

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_hood_on_can_lays_the_drake_sim_film(tmp_path, monkeypatch):
    films = []
    film_um = DrakeSimBackend.film_um

    def capture(self):
        film = film_um(self)
        films.append(film)
        return film

    monkeypatch.setattr(DrakeSimBackend, "film_um", capture)
    cfg = load_cell(ROOT / "sim_configs" / "hood_can.yaml")
    can_run = commission(cfg, tmp_path / "can", replay=False)
    assert can_run.summary.completed, can_run.summary.stop_reason
    trajectory = tmp_path / "can" / "plan" / "trajectory.npz"
    cfg = load_cell(ROOT / "sim_configs" / "hood.yaml")
    sim_run = commission(cfg, tmp_path / "sim", trajectory=trajectory, replay=False)
    assert sim_run.summary.completed, sim_run.summary.stop_reason
    can_film, sim_film = films
    n = len(can_film)
    assert n == len(sim_film)
    diff = np.abs(can_film - sim_film)
    print(f"film |CAN - drake-sim| max {diff.max():.2e} µm, mean {diff.mean():.2e} µm")
    assert diff.max() < 1.0
    assert sim_film.max() > 40  # paint was laid at all
    report = can_run.report["drivers"]["canopen-402"]
    frames = can.LogReader(str(tmp_path / "can" / report["bus_trace"]))
    syncs = np.array([m.timestamp for m in frames if m.arbitration_id == 0x80 and not m.is_rx])
    assert np.allclose(np.diff(syncs), 0.004, atol=2e-6)
    assert len(syncs) >= can_run.summary.cycles
