"""Ordering by robot time: the move-time model, and plan reporting both orders' cycle times."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stack.errors import ConfigError
from stack.ttoi import RobotTimeCost, endpoint_instance, move_time, solve


def test_move_time_by_hand():
    vmax, amax = np.array([1.0, 2.0]), np.array([2.0, 1.0])
    # joint 0: 0.5 rad <= v^2/a = 0.5 -> 2 sqrt(0.5 / 2) = 1.0 s
    # joint 1: 3 rad <= v^2/a = 4 -> 2 sqrt(3 / 1) = 3.4641 s  => the slower joint: 3.4641 s
    assert move_time([0, 0], [0.5, -3.0], vmax, amax) == pytest.approx(2 * np.sqrt(3))
    # joint 0: 2 rad > 0.5 -> cruise: 2 / 1 + 1 / 2 = 2.5 s; joint 1 still: 0
    assert move_time([1, 1], [-1, 1], vmax, amax) == pytest.approx(2.5)
    # joint 1: 5 rad > 4 -> 5 / 2 + 2 / 1 = 4.5 s
    assert move_time([0, 0], [0.1, 5.0], vmax, amax) == pytest.approx(4.5)


def test_robot_time_matrix_by_hand():
    q = np.array([[0.0, 0.0], [0.5, -3.0], [-1.5, 0.0]])
    cost = RobotTimeCost(q, vmax=[1.0, 2.0], amax=[2.0, 1.0])
    C = cost.matrix(np.zeros((3, 3)))
    expected = np.array(
        [
            [0.0, 2 * np.sqrt(3), 1.5 + 0.5],  # 1.5 rad at joint 0: 1.5 / 1 + 1 / 2
            [2 * np.sqrt(3), 0.0, 2 * np.sqrt(3)],  # joint 1 moves 3 rad either way
            [2.0, 2 * np.sqrt(3), 0.0],
        ]
    )
    assert np.allclose(C, expected)


def test_robot_time_orders_by_the_slowest_joint():
    """Under the robot-time cost the exact tour is the cheapest of all 8 tours (by hand)."""
    s = np.array([[0.0, 0, 0], [0.0, 0.1, 0], [5.0, 0, 0]])
    inst = endpoint_instance(s, s + [1.0, 0, 0])
    # joint 0 follows x; joint 1 makes stroke 1 a wrist flip away from the others
    q = np.array([[p[0], 3.0 if k // 2 == 1 else 0.0] for k, p in enumerate(inst.points)])
    cost = RobotTimeCost(q, vmax=[1.0, 1.0], amax=[1.0, 1.0])
    tour = solve(inst, cost, "exact")
    C = cost.matrix(inst.points)
    assert tour.transition_length == pytest.approx(
        min(
            C[1, 2] + C[3, 4] + C[5, 0],
            C[1, 4] + C[5, 2] + C[3, 0],
            C[1, 3] + C[2, 4] + C[5, 0],
            C[1, 5] + C[4, 2] + C[3, 0],
            C[1, 2] + C[3, 5] + C[4, 0],
            C[1, 4] + C[5, 3] + C[2, 0],
            C[1, 3] + C[2, 5] + C[4, 0],
            C[1, 5] + C[4, 3] + C[2, 0],
        )
    )


@pytest.mark.parametrize(
    "q,v,a,match",
    [
        (np.zeros((2, 2, 2)), [1, 1], [1, 1], "must be"),
        (np.zeros((2, 2)), [1, 1, 1], [1, 1], "must be"),
        (np.full((2, 2), np.nan), [1, 1], [1, 1], "finite"),
        (np.zeros((2, 2)), [1, 0], [1, 1], "> 0"),
    ],
)
def test_robot_time_cost_rejects_bad_input(q, v, a, match):
    with pytest.raises(ConfigError, match=match):
        RobotTimeCost(q, v, a)


def test_robot_time_cost_checks_the_vertex_count():
    with pytest.raises(ConfigError, match="3 joint configs for 4 vertices"):
        RobotTimeCost(np.zeros((3, 6)), np.ones(6), np.ones(6)).matrix(np.zeros((4, 3)))


def test_plan_reports_both_orders_and_keeps_the_faster(planned_plate_json):
    """`spraystack plan plate.yaml --json`, planned once per session (conftest)."""
    out, printed = planned_plate_json
    t = printed["ttoi"]
    report = json.loads((out / "report.json").read_text())
    assert report["ttoi"] == t
    assert t["cost"] == "robot_time"
    d, r = t["cycle_time_s_distance_order"], t["cycle_time_s_time_order"]
    assert d > 0 and r > 0
    assert t["order_used"] in ("distance", "robot_time")
    assert report["cycle_time_s"] == pytest.approx(min(d, r))
