"""JointPid (wam/pid.py) on its own: the time step's bounds, the reference ramp and what follow/hold keep (§8.5)."""

import numpy as np
import pytest

from cts_ros.wam import arm
from cts_ros.wam.config import DriverConfig
from cts_ros.wam.pid import MAX_LATE_PERIODS, JointPid


def test_time_step_is_the_measured_period_within_bounds():
    cfg = DriverConfig()
    pid = JointPid(cfg)
    T = cfg.period
    assert pid.time_step(10.0) == T                               # first step: the nominal period
    assert pid.time_step(10.0 + 1.5 * T) == pytest.approx(1.5 * T)
    assert pid.time_step(10.0 + 1.5 * T + 0.1 * T) == 0.5 * T     # early: at least half a period
    assert pid.time_step(100.0) == MAX_LATE_PERIODS * T           # a stall: at most MAX_LATE_PERIODS


def test_reference_ramps_at_the_velocity_limit_and_pid_sums_as_libbarrett():
    cfg = DriverConfig(gravity_compensation=False)
    pid = JointPid(cfg)
    q = np.zeros(arm.DOF)
    pid.follow(q)
    ts = cfg.period
    target = np.full(arm.DOF, 1.0)
    tau = pid.torques(q.tolist(), target.tolist(), [0.0] * arm.DOF, ts)
    vl = np.array(cfg.velocity_limits)
    assert np.allclose(pid.ref, vl * ts)                          # one step of the ramp, not the whole jump
    # e(k-1) = 0 and the integral starts at 0: u = kp·e + kd·e/Ts, clamped to the control signal limit
    e = vl * ts
    u = np.array(cfg.kp) * e + np.array(cfg.kd) * e / ts
    assert np.allclose(tau, np.minimum(u, cfg.control_signal_limit))
    assert np.allclose(pid.e_prev, e) and np.all(pid.integral == 0.0)
    pid.torques(q.tolist(), target.tolist(), [0.0] * arm.DOF, ts)
    assert np.allclose(pid.integral, np.array(cfg.ki) * ts * e)   # integral += ki·Ts·e(k-1)


def test_torque_limit_applies_after_gravity():
    cfg = DriverConfig()
    pid = JointPid(cfg)
    q = np.zeros(arm.DOF)
    pid.follow(q)
    tau = pid.torques(q.tolist(), q.tolist(), [100.0] * arm.DOF, cfg.period)
    assert np.allclose(tau, cfg.torque_limits)


def test_follow_clears_and_hold_keeps_the_integral():
    cfg = DriverConfig()
    pid = JointPid(cfg)
    q = np.zeros(arm.DOF)
    pid.follow(q)
    for _ in range(3):
        pid.torques(q.tolist(), [0.5] * arm.DOF, [0.0] * arm.DOF, cfg.period)
    integral = pid.integral.copy()
    assert np.any(integral != 0.0)
    pid.hold(q + 0.1)
    assert np.array_equal(pid.ref, q + 0.1) and np.array_equal(pid.integral, integral)
    pid.follow(q)
    assert np.array_equal(pid.ref, q) and not pid.integral.any() and not pid.e_prev.any()
