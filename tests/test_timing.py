"""TOPP-RA timing: limits at the control period, cruise speed, infeasible speed, valve events."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import run_in_process
from synthetic import synthetic_raster_path

from stack.errors import ConfigError, PlanningError
from stack.motion import timing
from stack.motion.kinematics import IKOptions, solve_gun_path
from stack.motion.robot import ROBOTS_DIR, build_robot_model, builtin_robot_yaml
from stack.motion.timing import TimingOptions, time_joint_path

V = 0.2563
ROOT = Path(__file__).resolve().parents[1]
PLATE_CELL = ROOT / "sim_configs" / "plate.yaml"


@pytest.fixture(scope="module")
def paint6():
    return build_robot_model(builtin_robot_yaml("paint6"))


@pytest.fixture(scope="module")
def planned(paint6):
    gp = synthetic_raster_path(size=(0.21, 0.5), speed_m_s=V)
    jp = solve_gun_path(paint6, gp, IKOptions(min_distance_m=None))
    assert jp.success.all()
    return gp, jp, time_joint_path(paint6, gp, jp)


def test_limits_hold_at_control_period(paint6, planned):
    _, _, tt = planned
    dt = tt.control_period_s
    assert dt == 0.004 and np.allclose(np.diff(tt.time_s), dt)
    assert np.all(np.abs(tt.qd) <= paint6.velocity_limits * (1 + 1e-9))
    assert np.all(np.abs(tt.qdd) <= paint6.acceleration_limits * (1 + 1e-9))
    assert np.all(tt.q >= paint6.position_lower) and np.all(tt.q <= paint6.position_upper)
    assert tt.report.joint_limits_ok
    # velocities are consistent with positions (trapezoid rule), accelerations with velocities
    dq = np.diff(tt.q, axis=0)
    assert np.abs(dq - 0.5 * dt * (tt.qd[1:] + tt.qd[:-1])).max() < 1e-4
    fd_acc = np.diff(tt.qd, axis=0) / dt
    assert np.all(np.abs(fd_acc) <= paint6.acceleration_limits * 1.01)
    # at rest at both ends
    assert np.allclose(tt.qd[0], 0) and np.allclose(tt.qd[-1], 0)


def test_cruise_speed_within_2_percent(paint6, planned):
    gp, _, tt = planned
    r = tt.report
    assert r.speed_issues == () and r.tool_speed_within_2pct_fraction == 1.0
    v = tt.tcp_speed_m_s[tt.painted]
    assert r.painted_samples > 100 and np.all(np.abs(v / V - 1) <= 0.02)
    # independent check: finite differences of FK positions along painted samples
    p = tt.tcp_position_m
    both = tt.painted[1:] & tt.painted[:-1]
    fd = np.linalg.norm(np.diff(p, axis=0), axis=1)[both] / tt.control_period_s
    assert np.all(np.abs(fd / V - 1) <= 0.02)
    # blended: the gun arrives at each paint edge at speed and never stops in between
    strokes = [s for s in tt.segments if s.kind == "stroke"]
    assert len(strokes) == 3 and all(s.speed_scale == 1.0 for s in strokes)
    for st in strokes:
        first_painted = np.nonzero((tt.stroke_id == st.stroke) & tt.painted)[0][0]
        assert tt.tcp_speed_m_s[first_painted] >= 0.98 * V
    inner = tt.tcp_speed_m_s[np.nonzero(tt.painted)[0][0] : np.nonzero(tt.painted)[0][-1]]
    assert inner.min() > 0.2 * V
    # TCP runs on the 3.1 m offset sphere: painted length 0.5 m * 3.1 / 3 per stroke
    assert r.spray_time_s == pytest.approx(3 * 0.5 * 3.1 / 3.0 / V, rel=0.01)
    assert r.path_length_m["spray"] > 3 * 0.6
    assert r.transitions["mode"] == "blended" and r.transitions["rest_to_rest_fallbacks"] == 0
    assert r.transitions["by_kind"]["turnaround"]["count"] == 2


def test_rest_to_rest_stops_at_every_stroke_end(paint6, planned):
    gp, jp, blended = planned
    tt = time_joint_path(paint6, gp, jp, TimingOptions(transitions="rest_to_rest"))
    r = tt.report
    assert r.tool_speed_within_2pct_fraction == 1.0 and r.joint_limits_ok
    # accelerates only in the lead-in: each stroke starts at rest and is at speed at the edge
    for st in [s for s in tt.segments if s.kind == "stroke"]:
        m = tt.stroke_id == st.stroke
        assert tt.tcp_speed_m_s[np.nonzero(m)[0][0]] < 0.25 * V
        assert tt.tcp_speed_m_s[np.nonzero(m)[0][-1]] < 0.25 * V
        first_painted = np.nonzero(m & tt.painted)[0][0]
        assert tt.tcp_speed_m_s[first_painted] >= 0.98 * V
    assert [s.kind for s in tt.segments] == ["stroke", "air"] * 2 + ["stroke"]
    # the same painted time, more time between the strokes
    assert r.spray_time_s == pytest.approx(blended.report.spray_time_s, rel=1e-3)
    t_rest, t_blend = r.transitions["total_s"], blended.report.transitions["total_s"]
    assert t_blend < 0.85 * t_rest
    assert r.cycle_time_s - t_rest == pytest.approx(blended.report.cycle_time_s - t_blend, abs=0.02)


def test_valve_events_lead_the_paint_edge(paint6, planned):
    _, _, tt = planned
    od = paint6.description.gun.valve_open_delay_s
    cd = paint6.description.gun.valve_close_delay_s
    ev = tt.valve_events
    assert len(ev) == 6 and [e.open for e in ev] == [True, False] * 3
    for e in ev:
        delay = od if e.open else cd
        assert e.time_s == pytest.approx(e.paint_edge_time_s - delay, abs=1e-9)
    # the gun reaches the paint edge when the painted samples begin
    for e in ev[0::2]:
        k = int(np.searchsorted(tt.time_s, e.paint_edge_time_s))
        assert tt.painted[k] and not tt.painted[k - 2]
    # sampled valve state follows the commands
    k_open = int(np.ceil(ev[0].time_s / tt.control_period_s))
    assert tt.valve_open[k_open] and not tt.valve_open[k_open - 1]
    assert tt.valve_open.sum() == pytest.approx(tt.painted.sum(), rel=0.05)


def test_custom_valve_delays(paint6, planned):
    gp, jp, _ = planned
    tt = time_joint_path(
        paint6, gp, jp, TimingOptions(valve_open_delay_s=0.2, valve_close_delay_s=0.0)
    )
    e0, e1 = tt.valve_events[:2]
    assert e0.paint_edge_time_s - e0.time_s == pytest.approx(0.2)
    assert e1.paint_edge_time_s == pytest.approx(e1.time_s)


def test_program_starting_on_a_stroke_begins_with_the_valve_shut(paint6, planned):
    """A 0.5 s valve delay on the first stroke's lead-in: the program starts with a dwell at
    the first pose, so the valve opens at the second sample at the earliest, never at t = 0."""
    gp, jp, tt = planned
    assert gp.stroke_id[0] >= 0  # the synthetic raster starts on a stroke
    slow = time_joint_path(paint6, gp, jp, TimingOptions(valve_open_delay_s=0.5))
    first = slow.valve_events[0]
    dt = slow.control_period_s
    assert first.open and dt - 1e-9 <= first.time_s < 2 * dt + 1e-9
    assert first.paint_edge_time_s - first.time_s == pytest.approx(0.5)
    assert not slow.valve_open[0] and slow.valve_open[2]
    dwell = int(round((slow.report.cycle_time_s - tt.report.cycle_time_s) / dt))
    assert dwell > 0 and np.allclose(slow.q[: dwell + 1], slow.q[0])
    assert np.allclose(slow.qd[: dwell + 1], 0.0)


def test_valve_stays_open_when_the_next_opening_comes_before_the_closing(paint6, planned):
    """0.5 s opening delay, ~0.4 s between paint edges: the next stroke's open command falls
    before this stroke's close command. Closing in between would shut the valve on the next
    stroke (open, open, close: the second stroke unpainted), so the spans are one, said."""
    gp, jp, _ = planned
    slow = time_joint_path(paint6, gp, jp, TimingOptions(valve_open_delay_s=0.5))
    ev = slow.valve_events
    assert [e.open for e in ev] == [True, False]
    assert (ev[0].stroke, ev[1].stroke) == (0, int(gp.stroke_id.max()))
    t = slow.time_s
    inside = (t >= ev[0].time_s) & (t < ev[1].time_s)
    assert np.array_equal(slow.valve_open, inside)  # open through both transitions
    said = [w for w in slow.report.warnings if "stays open across the transition" in w]
    assert len(said) == int(gp.stroke_id.max())
    assert said[0].startswith("strokes 0 and 1: the valve stays open")


def test_unreachable_speed_reported_with_reachable_speed(paint6):
    gp = synthetic_raster_path(size=(0.07, 0.5), speed_m_s=2.0)  # 2 m/s after a 60 mm lead-in
    jp = solve_gun_path(paint6, gp, IKOptions(min_distance_m=None))
    tt = time_joint_path(paint6, gp, jp)
    (issue,) = tt.report.speed_issues
    assert issue.stroke == 0 and issue.target_speed_m_s == pytest.approx(2.0)
    assert 0.0 < issue.reachable_speed_m_s < 2.0 and issue.shortfall_fraction > 0.02
    assert 0.0 <= issue.arc_position_m <= 0.5 and issue.retimed
    assert "acceleration" in issue.limiting
    # the stroke was re-timed and now cruises at the reachable speed
    v = tt.tcp_speed_m_s[tt.painted]
    assert np.all(np.abs(v / issue.reachable_speed_m_s - 1) <= 0.02)
    assert tt.report.tool_speed_within_2pct_fraction == 0.0
    assert tt.report.joint_limits_ok
    # a readable line, in the report dict too (the plan CLI prints it)
    reach = 1e3 * issue.reachable_speed_m_s
    msg = issue.message()
    assert msg.startswith(f"stroke 0 (patch 0): 2000 mm/s wanted, {reach:.0f} mm/s reachable (")
    assert "re-timed at" in msg and f"about {2.0 / issue.reachable_speed_m_s:.2g}x" in msg
    assert issue.to_dict()["message"] == msg and "\n" not in msg
    with pytest.raises(PlanningError) as exc:
        time_joint_path(paint6, gp, jp, TimingOptions(on_unreachable_speed="raise"))
    # "raise" reports the speed that can be held, not the target (it used to say 2.000 m/s)
    text = str(exc.value)
    said = float(re.search(r"wanted, (\d+) mm/s reachable", text).group(1))
    assert said == pytest.approx(reach, rel=0.03) and said < 0.9 * 2000
    assert "re-timed" not in text and "on_unreachable_speed is 'raise'" in text


def test_velocity_limited_speed(tmp_path):
    text = (ROBOTS_DIR / "paint6" / "robot.yaml").read_text()
    text = text.replace("urdf: paint6.urdf", f"urdf: {ROBOTS_DIR / 'paint6' / 'paint6.urdf'}")
    text = re.sub(r"velocity_deg_s: \d+", "velocity_deg_s: 5", text)  # a very slow arm
    (tmp_path / "robot.yaml").write_text(text)
    m = build_robot_model(tmp_path / "robot.yaml")
    assert m.velocity_limits[0] == pytest.approx(np.radians(5))
    gp = synthetic_raster_path(size=(0.07, 0.5), speed_m_s=V, lead_m=0.1)
    jp = solve_gun_path(m, gp, IKOptions(min_distance_m=None))
    tt = time_joint_path(m, gp, jp)
    (issue,) = tt.report.speed_issues
    assert "velocity limit of joint_" in issue.limiting
    assert issue.reachable_speed_m_s < V


def test_failed_poses_need_explicit_skip(paint6, planned):
    gp, jp, _ = planned
    import copy

    bad = copy.copy(jp)
    bad.success = jp.success.copy()
    bad.success[5] = False
    with pytest.raises(PlanningError, match="no IK solution"):
        time_joint_path(paint6, gp, bad)
    tt = time_joint_path(paint6, gp, bad, TimingOptions(allow_failed_poses=True))
    assert tt.report.skipped_poses == (5,)


@pytest.mark.slow
def test_hood_sized_program_end_to_end(paint6, tmp_path):
    from synthetic import synthetic_panel_mesh

    from stack.motion.trajectory import from_timed, load_trajectory, write_trajectory

    m = build_robot_model(builtin_robot_yaml("paint6"), workpiece=synthetic_panel_mesh())
    gp = synthetic_raster_path()
    jp = solve_gun_path(m, gp, IKOptions())
    assert jp.report.success_fraction >= 0.99 and jp.report.min_clearance_m >= 0.02
    tt = time_joint_path(m, gp, jp)
    assert tt.report.joint_limits_ok and tt.report.tool_speed_within_2pct_fraction >= 0.99
    write_trajectory(tmp_path, from_timed(tt, m.robot_id, {"name": "synthetic"}))
    assert len(load_trajectory(tmp_path, robot=m).time_s) == tt.report.samples


# ------------------------------------------------------------------ option bounds, size caps
@pytest.mark.parametrize(
    "values, message",
    [
        (
            {"control_period_s": 4.0e-6},
            "control_period_s: Input should be greater than or equal to 0.0001",
        ),
        (
            {"control_period_s": 0.0},
            "control_period_s: Input should be greater than or equal to 0.0001",
        ),
        ({"grid_per_knot": 10**9}, "grid_per_knot: Input should be less than or equal to 50"),
        ({"speed_margin": 0.0}, "speed_margin: Input should be greater than 0"),
        ({"speed_tolerance": 2.0}, "speed_tolerance: Input should be less than 1"),
        (
            {"valve_open_delay_s": -1.0},
            "valve_open_delay_s: Input should be greater than or equal to 0",
        ),
        (
            {"on_unreachable_speed": "ignore"},
            "on_unreachable_speed: Input should be 'reduce' or 'raise'",
        ),
    ],
)
def test_timing_options_are_bounded(values, message):
    from stack.scenario import parse_section

    with pytest.raises(ConfigError) as exc:
        parse_section(TimingOptions, values, "planner.timing")
    assert str(exc.value).startswith(f"planner.timing: {message}"), str(exc.value)


def test_too_many_samples_refused_before_sampling(paint6, planned, monkeypatch):
    gp, jp, tt = planned
    monkeypatch.setattr(timing, "MAX_SAMPLES", tt.report.samples - 10)
    with pytest.raises(PlanningError) as exc:
        time_joint_path(paint6, gp, jp)
    msg = str(exc.value)
    assert msg.startswith(f"the timed program takes {tt.report.cycle_time_s:.4g} s: ")
    assert f"at the 4 ms control period exceed the limit of {tt.report.samples - 10:,}" in msg
    assert msg.endswith("planner.timing.control_period_s (in s)")
    # one segment longer than the limit is refused before its dense checks allocate
    monkeypatch.setattr(timing, "MAX_SAMPLES", 50)
    with pytest.raises(PlanningError, match=r"^(stroke \d+|an air move) \(poses \d+-\d+\) takes"):
        time_joint_path(paint6, gp, jp)


# ------------------------------------------------------------------ plan CLI: speed and film
def test_plan_warnings_name_the_cause():
    from stack.cli.plan import plan_warnings
    from stack.scenario import parse_scenario

    cfg = parse_scenario({})  # 50 ± 10 µm
    film = {"mean": 80.0, "min": 70.0, "max": 90.0, "within_tolerance_fraction": 0.2}
    good = {**film, "within_tolerance_fraction": 1.0}
    issue = {
        "retimed": True,
        "target_speed_m_s": 0.9,
        "reachable_speed_m_s": 0.45,
        "limiting": "velocity limit of joint_2",
    }
    report = {
        "thickness_um": {**film, "samples": 200},
        "thickness_um_ideal_path": good,
        "strokes": 10,
        "joint_limits_ok": True,
        "timing": {"speed_issues": [issue], "warnings": []},
    }
    (w,) = plan_warnings(report, cfg, 90.0)
    assert w.startswith(
        "film: only 20.0 % of 200 points within 50 ± 10 µm (mean 80.0, min 70.0, max 90.0 µm; "
        "--min-in-tolerance 90 %): 1 of 10 strokes were painted slower than the 900 mm/s this "
        "film needs (reachable 450 mm/s), so their film is up to 2x thicker; lower the flow "
        "(paint.params.peak_rate_um_s) or raise paint.target_um so the gun speed is reachable"
    )
    assert plan_warnings(report, cfg, 15.0) == []
    issue.update(reachable_speed_m_s=0.8, limiting="joint acceleration limits: lead-in/lead-out")
    assert (
        ", so their film is up to 1.1x thicker; lengthen raster.lead_mm, lower the flow"
        in (plan_warnings(report, cfg, 90.0)[0])
    )
    report["timing"] = {"speed_issues": [], "warnings": ["stroke 3: valve opens 0.1 s early"]}
    film_w, timing_w = plan_warnings(report, cfg, 90.0)
    assert film_w.endswith("so timing loses it (speed ramps, valve delays): see tcp_speed.png")
    assert timing_w == "timing: stroke 3: valve opens 0.1 s early"
    report["thickness_um_ideal_path"] = film
    report["joint_limits_ok"] = False
    film_w, limits_w, _ = plan_warnings(report, cfg, 90.0)
    assert "the strokes miss it before timing too (20.0 % on the ideal path)" in film_w
    assert limits_w.startswith("the timed trajectory violates joint limits (see joints.png): ")
    assert "planner.ik.joint_limit_margin_rad" in limits_w  # and the fix (issue 9)


THIN_FILM = {  # plate.yaml with a 2 µm film: its 9.3 m/s gun speed is far out of reach
    "target_um: 50, tolerance_um: 10": "target_um: 2, tolerance_um: 1",
}


@pytest.fixture(scope="module")
def thin_film_plans(tmp_path_factory):
    """`spraystack plan` on the thin-film cell, plain and --strict. The cell is planned once:
    the --strict run is handed the plain run's plan of the same scenario (its digest
    checked), so it tests what --strict does with the plan, not the planning again."""
    import stack.jobs.plan as plan_job

    tmp = tmp_path_factory.mktemp("thin")
    text = PLATE_CELL.read_text()
    for old, new in THIN_FILM.items():
        assert old in text
        text = text.replace(old, new)
    (tmp / "thin.yaml").write_text(text)
    plan_cell, planned = plan_job.plan_cell, {}

    def plan_once(cfg, **kwargs):
        if not planned:
            planned[cfg.digest()] = plan_cell(cfg, **kwargs)
        return planned[cfg.digest()]  # a KeyError: another scenario than the plain run's

    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(plan_job, "plan_cell", plan_once)
        for name, extra in (("plain", []), ("strict", ["--strict"])):
            res = run_in_process(
                "plan", str(tmp / "thin.yaml"), "--out", str(tmp / name), *extra, cwd=ROOT
            )
            out[name] = (res.returncode, res.stdout, res.stderr, tmp / name)
    assert len(planned) == 1
    return out


def test_plan_prints_speed_issues_as_lines(thin_film_plans):
    rc, stdout, stderr, out = thin_film_plans["plain"]
    assert rc == 0, stderr
    lines = [ln for ln in stdout.splitlines() if ln.startswith("speed issue")]
    assert len(lines) == 6 and "{" not in stdout  # used to print the raw dicts
    for ln in lines[:5]:
        assert re.match(
            r"speed issue   stroke \d+ \(patch 0\): 9269 mm/s wanted, \d{3} mm/s reachable \(", ln
        ), ln
        assert "so its film is about" in ln
    assert lines[5] == "speed issue   ... and 5 more (report.json timing.speed_issues)"


def test_infeasible_paint_spec_is_loud(thin_film_plans):
    rc, stdout, stderr, out = thin_film_plans["plain"]
    assert rc == 0  # a warning by default
    warning = stderr.strip().splitlines()[-1]
    assert warning.startswith(
        "spraystack plan: WARNING: film: only 0.0 % of 200 points within 2 ± 1 µm (mean "
    )
    assert "10 of 10 strokes were painted slower than the 9269 mm/s this film needs" in warning
    assert warning.endswith(
        "x thicker; lower the flow (paint.params.peak_rate_um_s) or raise paint.target_um so "
        "the gun speed is reachable"
    )
    report = json.loads((out / "report.json").read_text())
    assert report["warnings"] == [warning.removeprefix("spraystack plan: WARNING: ")]
    rc, stdout, stderr, out = thin_film_plans["strict"]
    assert rc == 2 and stdout == "" and not out.exists()
    (line,) = stderr.strip().splitlines()[-1:]
    assert line.startswith("spraystack plan: error: film: only 0.0 % of 200 points within 2 ± 1")
    assert line.endswith(f"; --strict: nothing written to {out}")


# ------------------------------------------------------------------ torque (issue 21.6)
def _paint6_with_efforts(tmp_path, **efforts) -> Path:
    """paint6 with other URDF effort limits (N m), as a robot.yaml in ``tmp_path``."""
    urdf = (ROBOTS_DIR / "paint6" / "paint6.urdf").read_text()
    for joint, effort in efforts.items():
        urdf = re.sub(
            rf'(<joint name="{joint}".*?effort=")[0-9.]+(")', rf"\g<1>{effort}\g<2>", urdf,
            flags=re.S,
        )  # fmt: skip
    (tmp_path / "paint6.urdf").write_text(urdf)
    (tmp_path / "robot.yaml").write_text((ROBOTS_DIR / "paint6" / "robot.yaml").read_text())
    return tmp_path / "robot.yaml"


def _drake_torques(model, tt) -> np.ndarray:
    """Joint torques of a sampled trajectory from Drake's inverse dynamics (gravity included),
    the accelerations by finite differences of the sampled velocities: a reference that
    shares nothing with the planner's torque coefficients."""
    from pydrake.multibody.tree import MultibodyForces

    plant = model.plant
    _, ctx = model.create_context()
    forces = MultibodyForces(plant)
    qdd = np.gradient(tt.qd, tt.control_period_s, axis=0)
    out = np.empty_like(tt.q)
    for k in range(len(tt.q)):
        plant.SetPositions(ctx, tt.q[k])
        plant.SetVelocities(ctx, tt.qd[k])
        forces.SetZero()
        plant.CalcForceElementsContribution(ctx, forces)  # gravity
        out[k] = plant.CalcInverseDynamics(ctx, qdd[k], forces)
    return out


def test_torque_limits_hold_and_are_reported(paint6, planned, tmp_path):
    """The planned torques (and Drake's own inverse dynamics of the samples) stay inside the
    URDF efforts; with a weak shoulder the transitions slow down to keep it there."""
    gp, jp, tt = planned
    from stack.motion.plant import urdf_effort_limits

    efforts = urdf_effort_limits(paint6.description.urdf_path)
    limits = np.array([efforts[n] for n in paint6.joint_names])
    ref = np.abs(_drake_torques(paint6, tt)).max(axis=0) / limits
    peak = np.array(tt.report.peak_torque_fraction)
    assert np.all(peak <= 1.0) and np.all(ref <= 1.0)
    np.testing.assert_allclose(peak, ref, atol=0.03)
    assert tt.torque_nm.shape == tt.q.shape
    # a shoulder 40 % over its worst gravity load on this raster: torque now limits the
    # transitions, which take longer, and still no joint goes past its effort
    grav = np.max(tt.report.gravity_torque_fraction[1]) * limits[1]
    weak = build_robot_model(_paint6_with_efforts(tmp_path, joint_2=f"{1.4 * grav:.1f}"))
    jp_w = solve_gun_path(weak, gp, IKOptions(min_distance_m=None))
    tw = time_joint_path(weak, gp, jp_w)
    ref_w = np.abs(_drake_torques(weak, tw)).max(axis=0)[1] / (1.4 * grav)
    assert tw.report.peak_torque_fraction[1] <= 1.0 and ref_w <= 1.02
    assert tw.report.peak_torque_fraction[1] > 0.85  # the limit is what holds it back
    assert tw.report.transitions["total_s"] > 1.05 * tt.report.transitions["total_s"]
    off = time_joint_path(weak, gp, jp_w, TimingOptions(torque_limits=False))
    assert off.report.peak_torque_fraction == ()


def test_gravity_load_over_an_effort_limit_is_refused(planned, tmp_path):
    gp, _, _ = planned
    weak = build_robot_model(_paint6_with_efforts(tmp_path, joint_2="100"))
    jp = solve_gun_path(weak, gp, IKOptions(min_distance_m=None))
    with pytest.raises(PlanningError) as exc:
        time_joint_path(weak, gp, jp)
    msg = str(exc.value)
    assert msg.startswith("joint_2: gravity alone needs ") and "at pose 0 (stroke 0, TCP at" in msg
    assert "over its effort limit 100 N·m" in msg and "\n" not in msg


def test_jerk_filter_bounds_the_jerk_at_a_small_cost(paint6, planned):
    """The FIR filter on the transitions' path acceleration halves the jerk; it costs half a
    window at each rest end and the edge speed held near each paint edge, no more."""
    gp, jp, tt = planned
    raw = time_joint_path(paint6, gp, jp, TimingOptions(jerk_time_s=0.0))
    cost = tt.report.cycle_time_s - raw.report.cycle_time_s
    window = TimingOptions().jerk_time_s
    assert 0.0 <= cost < window * tt.report.transitions["count"]
    assert max(tt.report.max_jerk_rad_s3) < 0.5 * max(raw.report.max_jerk_rad_s3)
    assert tt.report.joint_limits_ok and tt.report.tool_speed_within_2pct_fraction == 1.0


def test_a_reversed_stroke_reuses_its_timing_mirrored(paint6, planned):
    """The painted part of a stroke is timed once per solution: flown backwards it is the
    same motion mirrored in time (same duration, the same speeds at mirrored places)."""
    from stack.ttoi.graph import Tour, Visit
    from stack.ttoi.gunpath import gun_path

    gp, jp, tt = planned
    cache = timing.TimingCache()
    a = time_joint_path(paint6, gp, jp, cache=cache)
    hits = cache.hits
    # the same strokes, every one flown the other way on the same joint solutions
    visits = tuple(Visit(k, True) for k in range(len(gp.strokes)))
    rev = gun_path(gp.strokes, Tour(visits, 0.0, 0.0), retract=0.03, step=0.01)
    b_jp = solve_gun_path(paint6, rev, IKOptions(min_distance_m=None))
    for k in range(len(gp.strokes)):
        b_jp.q[rev.stroke_id == k] = jp.q[gp.stroke_id == k][::-1]
    b = time_joint_path(paint6, rev, b_jp, cache=cache)
    assert cache.hits == hits + 3
    sa = [s for s in a.segments if s.kind == "stroke"]
    sb = [s for s in b.segments if s.kind == "stroke"]
    for x, y in zip(sa, sb, strict=True):
        assert x.duration_s == pytest.approx(y.duration_s, abs=1e-9)
    assert b.report.tool_speed_within_2pct_fraction == 1.0
