"""The autopilot's allocation keeps the field along the commanded axis (issue 13).

The Ni body is a soft magnet: it turns to the field. An allocation whose field lies far off
the commanded axis turns the robot whatever heading was asked (measured in the row layout
seed 403: the field 64 degrees off, the robot turning 2 degrees per frame, the part slipping
off the probe at the same spot on four attempts). The actuator re-solves such answers from
more starts.

Random cases from a documented range: robot 1-5 (Table I), Ni centre anywhere within 2 mm
of the dish centre, any heading, pulls of 1-10 uN along the heading (the autopilot's push
and travel pulls). The field direction is read from the coil model directly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ufsmm_sim.catalog import load_rig, load_robot
from ufsmm_sim.control.actuation import ActuationConfig, Actuator
from ufsmm_sim.control.controller import ForceRequest, push_axis
from ufsmm_sim.geometry import robot_shape

LIMIT_DEG = 10.0


def _off_axis_deg(act: Actuator, robot, pose, currents) -> float:
    """Angle between the in-plane field at the Ni centre and the body's axis line, deg."""
    p = robot_shape(robot).ni_position(pose)
    B, _ = act.coils.field_gradient(np.asarray(p, dtype=float), currents)
    b = np.asarray(B[0][:2])
    a = push_axis(float(pose[2]))
    return math.degrees(math.acos(min(1.0, abs(float(b @ a)) / float(np.hypot(*b)))))


def test_allocated_field_stays_along_the_commanded_axis():
    """On 150 random draws the single-start solve (the former autopilot allocation, kept as
    ``retry_starts=1``) leaves the field more than 10 degrees off the axis on some draws
    (measured: 10 of 200 for robot 5); with the re-solve none is, and no answer is worse
    aligned than the single-start one."""
    rng = np.random.default_rng(20261216)
    rig = load_rig()
    acts = {}
    single_bad = 0
    worst = 0.0
    for _ in range(150):
        rid = int(rng.integers(1, 6))
        if rid not in acts:
            robot = load_robot(rid)
            acts[rid] = (
                robot,
                Actuator.for_robot(robot, rig, ActuationConfig(retry_starts=1)),
                Actuator.for_robot(robot, rig, ActuationConfig.autopilot()),
            )
        robot, single, fixed = acts[rid]
        r = 2e-3 * math.sqrt(rng.uniform())
        phi = rng.uniform(0, 2 * math.pi)
        th = rng.uniform(-math.pi, math.pi)
        pose = np.array([r * math.cos(phi), r * math.sin(phi), th])
        req = ForceRequest(rng.uniform(1e-6, 10e-6) * push_axis(th), th)
        a1 = _off_axis_deg(single, robot, pose, single.currents(pose, req))
        a2 = _off_axis_deg(fixed, robot, pose, fixed.currents(pose, req))
        single_bad += a1 > LIMIT_DEG
        assert a2 <= a1 + 1e-9, (rid, pose, req)
        worst = max(worst, a2)
    assert single_bad >= 1  # the draws contain the failure the re-solve is for
    assert worst <= LIMIT_DEG, worst


def test_alignment_settings_are_checked():
    with pytest.raises(ValueError, match="retry_starts"):
        ActuationConfig(retry_starts=0)
    with pytest.raises(ValueError, match="max_field_angle_rad"):
        ActuationConfig(max_field_angle_rad=0.0)
