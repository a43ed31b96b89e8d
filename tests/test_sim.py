"""Drake-simulated backend: tracking, valve timing, film, faults, refusal, SIGINT, replay."""

from __future__ import annotations

import base64
import csv
import json
import math
import os
import re
import signal

import numpy as np
import pytest

from stack.deposition.models import ParabolicModel
from stack.hal.executor import Clock, Executor, ExecutorOptions, PreflightError
from stack.hal.faults import FaultSpec
from stack.hal.interfaces import Lifecycle
from stack.motion.robot import builtin_robot_yaml, load_robot_description
from stack.motion.trajectory import TrajectoryFile, ValveDelays
from stack.sim import DrakeSimOptions, SimOptions, create_backend
from stack.sim.devices import ValveModel
from stack.surface.coating import SprayProgram, predict_thickness
from stack.surface.workpiece import load_workpiece

DT = 0.004
PAINT6 = load_robot_description(builtin_robot_yaml("paint6"))
OPEN_DELAY = PAINT6.gun.valve_open_delay_s  # 0.06 s
CLOSE_DELAY = PAINT6.gun.valve_close_delay_s  # 0.04 s
SWEEP_RAD = 0.4  # joint_1 sweep; the TCP (1.227 m from the axis) travels ~0.49 m
DURATION_S = 4.0
VALVE_S = (1.2, 2.8)  # commanded open


def sweep_trajectory(robot=PAINT6, joint_names=None, home=None) -> TrajectoryFile:
    """joint_1 from home through SWEEP_RAD with a cosine profile (rest to rest), valve open
    in the middle; the gun (pointing down at home) sweeps an arc over the plate."""
    names = tuple(joint_names or robot.joint_names)
    q_home = robot.home if home is None else home
    t = np.arange(int(round(DURATION_S / DT)) + 1) * DT
    q = np.tile(q_home, (len(t), 1))
    qd = np.zeros_like(q)
    q[:, 0] += SWEEP_RAD * 0.5 * (1 - np.cos(np.pi * t / DURATION_S))
    qd[:, 0] = SWEEP_RAD * 0.5 * np.pi / DURATION_S * np.sin(np.pi * t / DURATION_S)
    valve = (t >= VALVE_S[0] - 1e-9) & (t < VALVE_S[1] - 1e-9)
    delays = ValveDelays.of(robot.gun)  # planned for the gun's own delays
    return TrajectoryFile(robot.robot_id, names, DT, t, q, qd, valve, valve_delays=delays)


def wide_trajectory() -> TrajectoryFile:
    """Every joint moves (rest to rest), peak joint speeds 0.4-1.2 rad/s, valve shut."""
    T = 3.0
    t = np.arange(int(round(T / DT)) + 1) * DT
    amp = np.array([0.6, 0.4, -0.4, 0.8, 0.6, 1.2])
    s = 0.5 * (1 - np.cos(2 * np.pi * t / T))
    sd = 0.5 * 2 * np.pi / T * np.sin(2 * np.pi * t / T)
    q = PAINT6.home + s[:, None] * amp
    qd = sd[:, None] * amp
    return TrajectoryFile(PAINT6.robot_id, PAINT6.joint_names, DT, t, q, qd, np.zeros(len(t), bool))


@pytest.fixture(scope="module")
def plate():
    """1.0 x 0.6 m plate 0.1 m below the home TCP, long side along the sweep."""
    return load_workpiece("demo:plate", units="m", pose=(1.20, 0.24, 1.2927, 0.0, 0.0, math.pi / 2))


def backend(plate=None, faults=(), meshcat=False, **opts):
    """The simulated cell; ``opts``: SimOptions (device behaviour), ``faults``: FaultSpec."""
    model = ParabolicModel.paper() if plate is not None else None
    return create_backend(
        builtin_robot_yaml("paint6"),
        workpiece=plate,
        deposition_model=model,
        options=DrakeSimOptions(meshcat=meshcat, faults=list(faults), options=SimOptions(**opts)),
        cell_id="test-cell",
        replay=meshcat,
    )


def staged(kind: str, **fields) -> FaultSpec:
    return FaultSpec(kind=kind, **fields)


def events(log_dir) -> list[dict]:
    with open(log_dir / "events.jsonl", encoding="utf-8") as fh:
        return [json.loads(line) for line in fh]


def samples(log_dir) -> list[dict]:
    with open(log_dir / "execution_log.csv", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def painted_run(plate, tmp_path_factory):
    log_dir = tmp_path_factory.mktemp("painted")
    be = backend(plate)
    traj = sweep_trajectory()
    summary = Executor(be, traj, log_dir=log_dir).run()
    yield be, traj, summary, log_dir
    be.close()


# ---------------------------------------------------------------------------- nominal run
def test_nominal_run_completes_and_tracks(painted_run):
    be, traj, s, log_dir = painted_run
    assert s.completed and s.stop_reason is None
    assert s.cycles == len(traj.time_s)
    # every sample, then one cycle that carries the drives' disable
    assert be.simulated_time_s == pytest.approx((len(traj.time_s) + 1) * DT, abs=1e-9)
    assert not be.arm.read().enabled
    # following error (command vs measured one cycle later, as the executor checks it)
    assert max(s.max_following_error_rad) < 1e-4
    tr = be.tracking()
    assert tr["cycles"] == s.cycles + 1 and max(tr["max_error_rad"]) < 1e-4
    assert max(tr["peak_torque_fraction"]) < 1.0  # never saturated
    assert not s.final_valve_open and not s.final_arm_enabled
    st = be.arm.read()
    assert not st.enabled and st.fault is None
    np.testing.assert_allclose(st.positions, traj.q[-1], atol=1e-4)
    assert [e["event"] for e in events(log_dir)][:2] == ["start", "valve"]


def test_multi_joint_tracking_well_under_a_milliradian():
    be = backend()
    traj = wide_trajectory()
    s = Executor(be, traj).run()
    assert s.completed
    err = np.array(s.max_following_error_rad)
    assert err.max() < 2e-4, err  # 0.2 mrad at up to 1.2 rad/s and 5 rad/s²
    be.close()


def test_unmodelled_payload_shows_as_small_following_error():
    """A 1 kg mass at the nozzle that the controller's model lacks: the PD absorbs it, with
    a following error that is largest on the light wrist joints."""
    be = backend(unmodelled_payload_kg=1.0)
    s = Executor(be, wide_trajectory()).run()
    assert s.completed
    err = np.array(s.max_following_error_rad)
    assert 1e-4 < err.max() < 5e-3, err
    assert err[:3].max() < err[3:].max()
    be.close()


def test_valve_reported_open_lags_command(painted_run):
    _, traj, s, log_dir = painted_run
    planned = VALVE_S[1] - VALVE_S[0]
    assert s.valve_planned_open_s == pytest.approx(planned, abs=DT)
    assert s.valve_commanded_open_s == pytest.approx(planned, abs=DT)
    # opens 60 ms late, closes 40 ms late: reported = commanded - (open - close delay)
    expected = s.valve_commanded_open_s - OPEN_DELAY + CLOSE_DELAY
    assert s.valve_reported_open_s == pytest.approx(expected, abs=1.01 * DT)
    rows = samples(log_dir)
    t = np.array([float(r["time_s"]) for r in rows])
    cmd = np.array([int(r["valve_cmd"]) for r in rows], bool)
    rep = np.array([int(r["valve_open"]) for r in rows], bool)
    t_cmd_open, t_cmd_close = t[cmd][0], t[cmd][-1] + DT
    t_rep_open, t_rep_close = t[rep][0], t[rep][-1] + DT
    # command takes effect at the end of its cycle, then the valve's own delay
    assert t_rep_open - t_cmd_open == pytest.approx(DT + OPEN_DELAY, abs=DT + 1e-9)
    assert t_rep_close - t_cmd_close == pytest.approx(DT + CLOSE_DELAY, abs=DT + 1e-9)
    assert not rep[t < VALVE_S[0]].any() and not rep[t > VALVE_S[1] + 0.1].any()


def test_film_only_where_the_simulated_gun_sprayed(painted_run, plate):
    be, traj, s, _ = painted_run
    film = be.film_um()
    pts = be.film_points
    assert film.shape == (len(plate.mesh.vertices),)
    # where the TCP was while paint flowed: y = r sin(q1) along the sweep
    r = 1.2273
    q_on = traj.q[
        (traj.time_s >= VALVE_S[0] + OPEN_DELAY) & (traj.time_s < VALVE_S[1] + CLOSE_DELAY), 0
    ]
    y_lo, y_hi = r * math.sin(q_on.min() + DT), r * math.sin(q_on.max())
    R = ParabolicModel.paper().radius_m
    ang = np.arctan2(pts[:, 1], pts[:, 0])
    rad = np.hypot(pts[:, 0], pts[:, 1])
    far = (
        (np.abs(rad - r) > R + 0.005)
        | (pts[:, 1] < y_lo - R - 0.01)
        | (pts[:, 1] > y_hi + R + 0.01)
    )
    assert far.sum() > 1000 and np.all(film[far] == 0)
    band = (
        (np.abs(rad - r) < 0.02)
        & (ang > math.asin(y_lo / r) + 0.06)
        & (ang < math.asin(y_hi / r) - 0.06)
    )
    assert band.sum() > 20 and film[band].min() > 20.0
    # equals the film the *ideal* gun would lay with the same valve timing, within 2 %
    mask = traj.time_s <= VALVE_S[1] + 0.2
    from stack.motion.robot import build_robot_model

    model = build_robot_model(builtin_robot_yaml("paint6"))
    P, A = model.tcp_points_axes(traj.q[mask])
    t_eff = traj.time_s[mask] + DT  # set-point k is reached at the end of its cycle
    flowing = (t_eff >= VALVE_S[0] + DT + OPEN_DELAY - 1e-9) & (
        t_eff < VALVE_S[1] + DT + CLOSE_DELAY - 1e-9
    )
    ideal = predict_thickness(
        ParabolicModel.paper(),
        SprayProgram.from_samples(P, A, t_eff, flowing),
        pts,
        plate.vertex_normals,
        plate.mesh,
    )
    assert np.abs(film - ideal).max() < 0.02 * ideal.max()
    assert be.simulated_spray_time_s() == pytest.approx(s.valve_reported_open_s, abs=DT)


# ---------------------------------------------------------------------------- faults
def assert_safe_stop(be, s, log_dir, reason_part, valve_was_open=True):
    """Stopped for ``reason_part``, valve closed first, drives disabled, all logged."""
    assert not s.completed
    assert reason_part in s.stop_reason
    assert s.final_arm_enabled is False and be.arm.read().enabled is False
    assert be.valve.read().commanded_open is False
    if not valve_was_open:
        assert s.final_valve_open is False
    # The executor returns after its ramp; a valve that was flowing needs its close delay
    # (40 ms) to stop. Let the cell run on: it must report closed within that delay.
    for _ in range(int(round(CLOSE_DELAY / DT)) + 1):
        assert be.cycle(be.simulated_time_s, DT).ok
    assert be.valve.read().open is False
    ev = events(log_dir)
    kinds = [e["event"] for e in ev]
    fault = next(e for e in ev if e["event"] == "fault")
    assert reason_part in fault["reason"]
    assert "safe_stop" in kinds and kinds.index("safe_stop") > kinds.index("fault")
    steps = [e.get("step") for e in ev if e["event"] == "safe_stop"]
    assert steps[0] == "valve close sent" and "drives disabled" in steps
    summary = ev[-1]
    assert summary["event"] == "summary" and summary["stop_reason"] == s.stop_reason


def run_with_faults(tmp_path, plate, *faults, **opts):
    be = backend(plate, faults=faults, **opts)
    s = Executor(be, sweep_trajectory(), log_dir=tmp_path).run()
    return be, s


def at_cycle(be, n: int, action) -> None:
    """Make ``be.cycle`` call ``action()`` on its n-th call, before stepping."""
    step = be.cycle
    calls = {"n": 0}

    def cycle(t, period):
        calls["n"] += 1
        if calls["n"] == n:
            action()
        return step(t, period)

    be.cycle = cycle


def test_summary_valve_closed_after_a_stop_mid_stroke(tmp_path):
    _, s = run_with_faults(
        tmp_path, None, staged("joint_lag", joint="joint_1", time_constant_s=0.5, at_s=1.0)
    )
    assert not s.completed and s.final_valve_open is False


def test_lagging_joint_trips_following_error(tmp_path):
    be, s = run_with_faults(
        tmp_path, None, staged("joint_lag", joint="joint_1", time_constant_s=0.5, at_s=1.0)
    )
    assert_safe_stop(be, s, tmp_path, "following error on joint_1")
    # tripped once the lag (v·τ ≈ 0.08 rad at full speed) exceeded 0.05 rad, after t = 1 s
    assert 1.0 < s.duration_s < 2.5


def test_sticking_joint_trips_following_error_and_stays_put(tmp_path):
    be, s = run_with_faults(tmp_path, None, staged("joint_stick", joint="joint_1", at_s=1.5))
    # The computed-torque controller still demands joint_1's acceleration, whose coupling
    # torque disturbs the light wrist: the first joint over the limit may be a wrist joint.
    assert_safe_stop(be, s, tmp_path, "following error on joint_")
    q_stuck = sweep_trajectory().q[int(1.5 / DT), 0]
    assert be.arm.read().positions[0] == pytest.approx(q_stuck, abs=2e-3)
    assert 1.5 < s.duration_s < 2.3


def test_valve_not_opening_is_a_valve_fault(tmp_path, plate):
    be, s = run_with_faults(tmp_path, plate, staged("valve_stuck_closed", at_s=0.0))
    assert_safe_stop(be, s, tmp_path, "spray valve not open")
    # detected open-delay + monitor margin after the command took effect
    assert s.duration_s == pytest.approx(VALVE_S[0] + DT + OPEN_DELAY + 0.1, abs=2 * DT)
    assert s.valve_reported_open_s == 0.0 and np.all(be.film_um() == 0)


def test_valve_not_opening_without_device_monitor_is_caught_by_the_executor(tmp_path):
    """A valve without its own monitor: the executor compares commanded and reported state."""
    be, s = run_with_faults(
        tmp_path, None, staged("valve_stuck_closed"), valve_monitor_margin_s=None
    )
    assert_safe_stop(be, s, tmp_path, "valve commanded open but not reported open")
    # the executor's window: the slower valve delay + executor.valve_confirm_margin_s
    window = max(OPEN_DELAY, CLOSE_DELAY) + 0.15
    assert s.valve_commanded_open_s == pytest.approx(window, abs=2 * DT)
    assert s.valve_reported_open_s == 0.0
    assert s.final_valve_open is False and s.final_arm_enabled is False


def test_estop_stops_safely_and_cuts_the_valve(tmp_path, plate):
    be, s = run_with_faults(tmp_path, plate, staged("estop", at_s=2.0))
    assert_safe_stop(be, s, tmp_path, "E-stop pressed")
    assert s.duration_s == pytest.approx(2.0, abs=2 * DT)
    assert be.io.read().estop_pressed
    # the safety relay had already de-energised the solenoid: paint stopped 40 ms later
    film_stop = be.simulated_spray_time_s()
    assert film_stop == pytest.approx(
        2.0 + CLOSE_DELAY - (VALVE_S[0] + DT + OPEN_DELAY), abs=2 * DT
    )
    # category-1 stop: drive power goes 0.5 s after the E-stop; then nothing re-enables
    while be.simulated_time_s < 2.0 + 0.5 + DT:
        assert be.cycle(be.simulated_time_s, DT).ok
    assert be.arm.enable().ok is False and not be.arm.read().enabled
    be.close()


@pytest.mark.parametrize(
    ("fault", "reason"),
    [
        (staged("door_open", at_s=0.8), "booth door open"),
        (staged("pressure_drop", at_s=0.8), "paint pressure"),
    ],
)
def test_interlocks_stop_the_run(tmp_path, fault, reason):
    be, s = run_with_faults(tmp_path, None, fault)
    assert_safe_stop(be, s, tmp_path, reason, valve_was_open=False)
    assert s.duration_s == pytest.approx(0.8, abs=2 * DT)


def test_drive_fault_reported_not_raised():
    """Beyond its own window the drive faults and brakes; the state carries the text."""
    be = backend(
        drive_following_error_rad=0.01, faults=(staged("joint_stick", joint="joint_1", at_s=1.0),)
    )
    s = Executor(be, sweep_trajectory(), ExecutorOptions(following_error_deg=28.6)).run()
    assert not s.completed and "arm fault: joint_" in s.stop_reason
    assert "drive following error" in s.stop_reason
    st = be.arm.read()
    assert st.fault and not st.enabled and not s.final_valve_open
    assert not be.arm.enable().ok
    assert be.arm.reset().ok and be.arm.read().fault is None


# ---------------------------------------------------------------------------- preflight etc.
def test_trajectory_for_another_robot_is_refused(tmp_path):
    orbit6 = load_robot_description(builtin_robot_yaml("orbit6"))
    traj = sweep_trajectory(orbit6)
    be = backend()
    with pytest.raises(PreflightError, match="planned for robot orbit6"):
        Executor(be, traj, log_dir=tmp_path).run()
    assert events(tmp_path)[-1]["event"] == "refused"
    assert be.simulated_time_s == 0.0 and not be.arm.read().enabled


def test_trajectory_for_another_cell_is_refused():
    traj = sweep_trajectory()
    traj.cell = {"name": "booth-2"}
    with pytest.raises(PreflightError, match="cell"):
        Executor(backend(), traj).run()


def test_trajectory_with_nan_is_refused_before_moving():
    traj = sweep_trajectory()
    traj.q[700, 2] = np.nan  # NaN compares false against every limit: must be caught apart
    be = backend()
    with pytest.raises(PreflightError, match="all q and qd must be finite"):
        Executor(be, traj).run()
    assert not be.arm.read().enabled and not be.valve.read().commanded_open


def test_robot_away_from_the_start_is_refused():
    be = create_backend(builtin_robot_yaml("paint6"), initial_q=PAINT6.home + 0.05)
    with pytest.raises(PreflightError, match="from the trajectory start"):
        Executor(be, sweep_trajectory()).run()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_mid_run_is_a_safe_stop(tmp_path, sig):
    """A real SIGINT / SIGTERM to this process at 1 s of simulated time (sent from inside a
    cycle, so it always lands while the executor's handler is installed)."""
    before = signal.getsignal(sig)
    be = backend()
    at_cycle(be, 250, lambda: os.kill(os.getpid(), sig))
    s = Executor(be, sweep_trajectory(), log_dir=tmp_path).run()
    assert_safe_stop(be, s, tmp_path, f"interrupted ({signal.Signals(sig).name})")
    assert s.duration_s == pytest.approx(250 * DT, abs=2 * DT)
    assert signal.getsignal(sig) is before  # handler restored


# ---------------------------------------------------------------------------- units
def test_valve_model_delays_and_cancellation():
    v = ValveModel(open_delay_s=0.06, close_delay_s=0.04, monitor_margin_s=None)
    v.command(True, 1.0)
    v.update(1.059)
    assert not v.flowing
    v.update(1.06)
    assert v.flowing
    v.command(False, 2.0)
    v.command(True, 2.01)  # reversed before the needle moved
    v.update(2.1)
    assert v.flowing
    v.set_power(False, 3.0)  # E-stop chain
    v.update(3.04)
    assert not v.flowing and v.commanded


def test_lifecycle_and_flow_setpoints():
    be = create_backend(builtin_robot_yaml("paint6"), activate=False)
    assert be.state is Lifecycle.INACTIVE
    assert not be.cycle(be.simulated_time_s, DT).ok  # not active
    assert not be.valve.write(0.0, DT, True).ok
    assert be.activate().ok and be.cycle(be.simulated_time_s, DT).ok
    assert be.simulated_time_s == pytest.approx(DT)
    assert not be.arm.write(0.0, DT, PAINT6.home).ok  # brakes on until enabled
    assert be.valve.set_flow(0.7, 0.4).ok and not be.valve.set_flow(1.5).ok
    st = be.valve.read()
    assert (st.flow_setpoint, st.atomising_air_setpoint) == (0.7, 0.4)
    t = be.simulated_time_s
    assert not be.cycle(t, 0.0025).ok and be.state is Lifecycle.FAULT  # not a multiple of 1 ms
    assert be.reset().ok and be.state is Lifecycle.INACTIVE
    assert be.robot_id == PAINT6.robot_id.to_dict() and be.cell_id == {}
    be.close()
    be.close()


def test_meshcat_replay_html(tmp_path, plate):
    be = backend(plate, meshcat=True, meshcat_fps=20.0)
    s = Executor(be, sweep_trajectory()).run()
    assert s.completed
    path = be.save_replay(tmp_path / "replay.html", target_um=50.0, tolerance_um=10.0)
    html = path.read_text(encoding="utf-8")
    assert html.lstrip().lower().startswith("<!doctype html")
    # the scene travels as base64 msgpack blobs: the robot, the animation, the film mesh
    blobs = [base64.b64decode(b) for b in re.findall(r"base64,([A-Za-z0-9+/=]+)", html)]
    animation = [b for b in blobs if b"animation" in b]
    assert animation and len(animation[0]) > 20_000  # ~80 frames of 10 bodies at 20 fps
    assert any(b"film_thickness" in b for b in blobs)
    assert any(b"link_6" in b for b in blobs)
    assert not list(tmp_path.glob(".replay.html.*"))  # no temp file left behind
    be.close()


def test_planned_raster_deposits_the_planned_coating():
    """Plan → IK → TOPP-RA → executor → simulated cell: the film the simulated gun lays equals
    the plan's prediction (same deposition model) to well under 1 % - the arm tracks to
    < 0.1 mrad and the valve delays are exactly those the planner led the events by."""
    from synthetic import synthetic_panel_mesh, synthetic_raster_path

    from stack.motion.kinematics import (
        IKOptions,
        solve_gun_path,
    )
    from stack.motion.robot import build_robot_model
    from stack.motion.timing import time_joint_path
    from stack.motion.trajectory import from_timed
    from stack.surface.workpiece import workpiece_from_mesh

    robot = build_robot_model(builtin_robot_yaml("paint6"))
    gun = synthetic_raster_path(size=(0.21, 0.5))
    jp = solve_gun_path(robot, gun, IKOptions(min_distance_m=None))
    tt = time_joint_path(robot, gun, jp)
    traj = from_timed(tt, robot.robot_id)
    part = workpiece_from_mesh(synthetic_panel_mesh(size=(0.21, 0.5), cell_m=0.01))
    model = ParabolicModel.paper()
    be = create_backend(
        builtin_robot_yaml("paint6"),
        workpiece=part,
        deposition_model=model,
        initial_q=traj.q[0],
    )
    s = Executor(be, traj).run()
    assert s.completed and max(s.max_following_error_rad) < 1e-4
    film = be.film_um()
    P, A = robot.tcp_points_axes(tt.q)
    plan = predict_thickness(
        model,
        SprayProgram.from_samples(P, A, tt.time_s, tt.painted),
        part.mesh.vertices,
        part.vertex_normals,
        part.mesh,
    )
    v = part.mesh.vertices
    inner = (np.abs(v[:, 0] - 0.95) < 0.07) & (np.abs(v[:, 1]) < 0.2)
    assert inner.sum() > 300 and film[inner].min() > 50
    assert np.abs(film - plan).max() < 0.01 * plan.max()
    assert film[inner].mean() == pytest.approx(plan[inner].mean(), rel=1e-3)
    assert be.simulated_spray_time_s() == pytest.approx(tt.report.spray_time_s, abs=2 * DT)
    be.close()


class StepClock:
    """A host clock that only moves when the executor sleeps or a cycle is made slow."""

    def __init__(self):
        self.t = 100.0

    def now(self):
        return self.t

    def sleep(self, s):
        self.t += s


def test_watchdog_trips_on_a_missed_cycle_in_real_time(tmp_path):
    """A backend cycle that blocks for 50 ms makes the next cycle start late: safe stop.

    The host clock is injected so the test does not depend on how real-time the CI host is.
    """
    be = backend(None)
    step = be.cycle
    calls = {"n": 0}
    host = StepClock()

    def slow_cycle(t, period):
        calls["n"] += 1
        host.t += 0.001  # every cycle costs 1 ms of the 4 ms period
        if calls["n"] == 300:  # 1.2 s in, with the valve about to open
            host.t += 0.05
        return step(t, period)

    be.cycle = slow_cycle
    clock = Clock(now=host.now, sleep=host.sleep)
    s = Executor(be, sweep_trajectory(), ExecutorOptions(), tmp_path, clock, realtime=True).run()
    assert_safe_stop(be, s, tmp_path, "watchdog: cycle 300 started 47.0 ms late", False)
    assert s.late_cycles == 1 and s.max_lateness_ms == pytest.approx(47.0)
    assert s.cycles == 300
    # the stop's ramp, valve confirmation and disable are paced at the control period too
    assert s.stop_cycles > 1
    assert host.t - 100.0 >= (300 + s.stop_cycles) * DT + 0.047 - 1e-9


def test_realtime_schedule_does_not_drift(tmp_path):
    """Cycle k starts at t0 + k*T however long each cycle took (absolute schedule)."""
    be = backend(None)
    step = be.cycle
    host = StepClock()
    rng = np.random.default_rng(3)

    def jittery_cycle(t, period):
        host.t += rng.uniform(0.0, 0.0035)
        return step(t, period)

    be.cycle = jittery_cycle
    clock = Clock(now=host.now, sleep=host.sleep)
    traj = sweep_trajectory()
    s = Executor(be, traj, ExecutorOptions(), tmp_path, clock, realtime=True).run()
    assert s.completed and s.late_cycles == 0
    assert host.t - 100.0 == pytest.approx(len(traj.time_s) * DT, abs=DT)
    be.close()


def test_setpoint_jump_in_the_file_is_refused_before_moving():
    traj = sweep_trajectory()
    traj.q[500:, 0] += 0.05  # a 2.9 deg step in one 4 ms cycle
    be = backend(None)
    with pytest.raises(
        PreflightError, match=r"q of joint 'joint_1' jumps 0\.05\d+ rad between samples 499 and 500"
    ):
        Executor(be, traj).run()
    assert be.simulated_time_s == 0.0 and not be.arm.read().enabled


@pytest.mark.parametrize(
    ("tamper", "message"),
    [
        (lambda t: t.valve_open.__setitem__(-1, True), "valve is open at the last sample"),
        (lambda t: t.valve_open.__setitem__(0, True), "valve is open at the first sample"),
        (
            lambda t: t.qd.__setitem__((700, 3), 50.0),
            "qd of joint 'joint_4' is 50.0000 rad/s at sample 700",
        ),
        (
            lambda t: t.time_s.__setitem__(slice(None), t.time_s / 2),
            "but sample 1 must be at 1 x control_period_s = 0.004 s",
        ),
    ],
)
def test_inconsistent_trajectory_is_refused_before_moving(tamper, message):
    traj = sweep_trajectory()
    tamper(traj)
    be = backend(None)
    with pytest.raises(PreflightError, match=re.escape(message)):
        Executor(be, traj).run()
    assert be.simulated_time_s == 0.0 and not be.arm.read().enabled


def test_setpoint_jump_is_still_caught_mid_run(tmp_path):
    """Defence in depth: a stream that changes under the executor (a bug) trips the check."""
    traj = sweep_trajectory()
    be = backend(None)

    def corrupt():
        traj.q[500:, 0] += 0.05

    at_cycle(be, 500, corrupt)
    s = Executor(be, traj, log_dir=tmp_path).run()
    assert_safe_stop(be, s, tmp_path, "set-point jump on joint_1")
    assert s.duration_s == pytest.approx(500 * DT, abs=DT)


def test_backend_that_raises_mid_run_still_gets_a_safe_stop(tmp_path):
    """A bug in a backend (an exception, not a Result) must not skip the safe stop."""
    be = backend(None)
    read = be.io.read
    calls = {"n": 0}

    def flaky_read(*args):
        calls["n"] += 1
        if calls["n"] == 500:  # 2.0 s in, valve open
            raise RuntimeError("PLC driver bug")
        return read(*args)

    be.io.read = flaky_read
    s = Executor(be, sweep_trajectory(), log_dir=tmp_path).run()
    assert_safe_stop(be, s, tmp_path, "executor error: RuntimeError: PLC driver bug")


def test_log_that_cannot_be_written_stops_the_run_safely(tmp_path, monkeypatch):
    """Disk full mid-stroke: the run stops (nothing unrecorded), valve closed, drives off."""
    import errno

    import stack.hal.executor as executor_module

    class DiskFull:
        def __init__(self, f, after):
            self.f, self.left = f, after

        def write(self, line):
            self.left -= 1
            if self.left < 0:
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.f.write(line)

        def close(self):
            self.f.close()

    class FillingLog(executor_module.ExecutionLog):
        def __init__(self, *a):
            super().__init__(*a)
            self.samples = DiskFull(self.samples, 500)  # 2.0 s in, valve open

    monkeypatch.setattr(executor_module, "ExecutionLog", FillingLog)
    be = backend(None)
    s = Executor(be, sweep_trajectory(), log_dir=tmp_path).run()
    assert not s.completed
    assert (
        s.stop_reason
        == "execution log cannot be written: OSError: [Errno 28] No space left on device"
    )
    assert s.duration_s == pytest.approx(500 * DT, abs=DT)
    assert s.final_valve_open is False and s.final_arm_enabled is False
    assert not be.valve.read().commanded_open and not be.arm.read().enabled


def test_simulator_failure_mid_stroke_closes_the_valve(tmp_path):
    """The backend cannot cycle any more (solver failure) with the valve open: the cell
    fails safe (solenoid de-energised, drives off) and the summary says so truthfully."""
    be = backend(None)
    advance = be.cell.advance
    calls = {"n": 0}

    def failing_advance(period):
        calls["n"] += 1
        if calls["n"] == 500:
            raise RuntimeError("solver diverged")
        return advance(period)

    be.cell.advance = failing_advance
    s = Executor(be, sweep_trajectory(), log_dir=tmp_path).run()
    assert s.stop_reason == "backend cycle failed: drake-sim: solver diverged"
    assert be.cell.valve.flowing is False and be.valve.read().open is False
    assert s.final_valve_open is False and s.final_arm_enabled is False
    reasons = [e.get("reason", "") for e in events(tmp_path) if e["event"] == "fault"]
    assert any(r.startswith("backend cannot cycle during the stop") for r in reasons)
    steps = [e.get("step") for e in events(tmp_path) if e["event"] == "safe_stop"]
    assert steps[0] == "valve close sent" and "valve confirmed closed" in steps


def test_valve_close_refused_at_the_end_is_a_fault(tmp_path):
    """The program ran to its end but the final close is not taken: not completed."""
    from stack.hal.interfaces import Result

    be = backend(None)
    write = be.valve.write
    writes = []

    def write_once_each(t, period, open_):
        writes.append(open_)
        return write(t, period, open_) if len(writes) <= 2 else Result.fail("PLC write timeout")

    be.valve.write = write_once_each
    s = Executor(be, sweep_trajectory(), log_dir=tmp_path).run()
    assert writes[:3] == [True, False, False]  # open, close in the stream, the final close
    assert not s.completed
    assert s.stop_reason == "valve close at the end of the run failed: PLC write timeout"
    assert s.final_arm_enabled is False


def test_valve_reported_open_at_the_end_is_a_fault(tmp_path):
    """The valve's feedback still says open after the program: a fault, reported."""
    from dataclasses import replace

    be = backend(None)
    read = be.valve.read
    done = {"program": False}
    be.valve.read = lambda *a: replace(read(*a), open=True) if done["program"] else read(*a)
    step = be.cycle
    n = len(sweep_trajectory().time_s)
    calls = {"n": 0}

    def cycle(t, period):
        calls["n"] += 1
        done["program"] = calls["n"] >= n
        return step(t, period)

    be.cycle = cycle
    s = Executor(be, sweep_trajectory(), log_dir=tmp_path).run()
    assert not s.completed
    assert s.stop_reason == "spray valve not reported closed at the end of the run"
    assert "spray valve not confirmed closed after the run" in s.faults
    assert s.final_valve_open is True and s.final_arm_enabled is False


def test_system_exit_inside_a_cycle_still_stops_safely(tmp_path):
    be = backend(None)

    def leave():
        raise SystemExit(3)

    at_cycle(be, 500, leave)
    with pytest.raises(SystemExit):
        Executor(be, sweep_trajectory(), log_dir=tmp_path).run()
    assert not be.valve.read().commanded_open and not be.arm.read().enabled
    steps = [e.get("step") for e in events(tmp_path) if e["event"] == "safe_stop"]
    assert steps[0] == "valve close sent" and "drives disabled" in steps


def test_valve_confirmation_follows_the_guns_declared_delays():
    """A gun declared with a 0.2 s open delay is not a valve fault; one slower than declared is."""
    from dataclasses import replace

    from stack.cli.plan import load_cell

    opt = load_cell(None).executor  # the demo cell's executor limits
    planned = replace(sweep_trajectory(), valve_delays=ValveDelays(0.2, 0.05))  # that gun's
    ex = Executor(backend(None, valve_open_delay_s=0.2, valve_monitor_margin_s=None), planned, opt)
    assert ex.valve_confirm_timeout_s == pytest.approx(0.35)
    assert ex.run().completed
    be = backend(None, valve_open_delay_s=0.4, valve_monitor_margin_s=None)
    s = Executor(be, planned, opt).run()
    assert s.stop_reason == "valve commanded open but not reported open after 0.35 s"


def test_approach_through_an_obstacle_is_refused_before_moving():
    """--approach: the slow joint move to the start is swept-checked like a planned one."""
    import trimesh

    from stack.jobs.run import _approach_check
    from stack.motion.robot import build_robot_model

    start = PAINT6.home.copy()
    start[0] -= 0.6  # the straight move back to home swings the gun through the box
    mid = (start + PAINT6.home) / 2
    box = trimesh.creation.box(extents=[0.12, 0.12, 0.12])
    box.apply_translation(build_robot_model(builtin_robot_yaml("paint6")).fk(mid).translation())
    model = build_robot_model(builtin_robot_yaml("paint6"), obstacles=[box])
    be = create_backend(builtin_robot_yaml("paint6"), initial_q=start)
    opt = ExecutorOptions(approach=True)
    check = _approach_check(model, 0.005)
    with pytest.raises(PreflightError, match="approach to the trajectory start refused: it brings"):
        Executor(be, sweep_trajectory(), opt, approach_check=check).run()
    assert be.simulated_time_s == 0.0 and not be.arm.read().enabled
    # a required clearance beyond the default 0.1 m query range is still enforced
    far = trimesh.creation.box(extents=[0.12, 0.12, 0.12])
    far.apply_translation(build_robot_model(builtin_robot_yaml("paint6")).fk(mid).translation())
    far.apply_translation([0, 0, -0.25])  # 0.21 m below the nozzle's sweep
    far_model = build_robot_model(builtin_robot_yaml("paint6"), obstacles=[far])
    path = np.linspace(start, PAINT6.home, 50)
    assert _approach_check(far_model, 0.005)(path) is None
    assert "within" in _approach_check(far_model, 0.5)(path)
    # the same approach with the box out of the way is taken
    clear = _approach_check(build_robot_model(builtin_robot_yaml("paint6")), 0.005)
    be = create_backend(builtin_robot_yaml("paint6"), initial_q=start)
    s = Executor(be, sweep_trajectory(), opt, approach_check=clear).run()
    assert s.completed and s.cycles > len(sweep_trajectory().time_s)


def test_a_refused_valve_close_is_resent_during_the_stop(tmp_path):
    """A close command lost on the bus (write timeout) is sent again until it is taken."""
    from stack.hal.interfaces import Result

    traj = sweep_trajectory()
    be = backend(None)
    write = be.valve.write
    refused = {"left": 3}

    def flaky_write(t, period, open_):
        if not open_ and refused["left"] > 0:
            refused["left"] -= 1
            return Result.fail("PLC write timeout")
        return write(t, period, open_)

    be.valve.write = flaky_write

    def corrupt():
        traj.q[500:, 0] += 0.05

    at_cycle(be, 500, corrupt)  # 2.0 s in, valve open: a set-point jump stops the run
    s = Executor(be, traj, log_dir=tmp_path).run()
    assert "set-point jump" in s.stop_reason and refused["left"] == 0
    assert s.final_valve_open is False and not be.valve.read().commanded_open
    steps = [e.get("step") for e in events(tmp_path) if e["event"] == "safe_stop"]
    assert "valve confirmed closed" in steps
