"""The WAM driver's PID (§8.5) in closed loop with the simulated arm: holding, tracking, saturation.

The Rig (wam_rig.py) steps the driver and the simulated bus on one simulated clock (start-up included), so results
do not depend on this machine's speed or load; its fixture ends every test by checking the fake's violation log: the
driver never sent an invalid or out-of-limit frame. Sections (§) refer to the WAM CAN fact sheet (barrett-wam-can.md).
"""

import numpy as np

from cts_ros.wam import arm, protocol as pr
from cts_ros.wam.config import DriverConfig
from wam_rig import Rig, model_fixture, rig_fixture  # noqa: F401 - the fixtures model and rig


# --------------------------------------------------------------------------- closed loop

def test_idle_arm_gets_no_motion(rig):
    rig.start(activate=False)
    ok, why = rig.drv.set_command(np.clip(rig.drv.q, arm.JOINT_LOWER, arm.JOINT_UPPER), rig.t)
    assert not ok and "not active" in why
    res = rig.run(100)
    assert all(x.fresh for x in res) and not rig.drv.active
    # the torque frames keep the heartbeat and carry gravity compensation, but the idle pucks ignore them
    assert rig.torque_frames() and np.all(rig.sim.motor_torque() == 0)


def test_holds_against_gravity(rig):
    rig.start()
    q0 = rig.drv.q.copy()
    res = rig.run(500)
    assert all(x.fresh for x in res)
    assert np.max(np.abs(rig.sim.q - q0)) < 0.01
    assert abs(res[-1].effort[1]) > 5.0      # J2 carries gravity at home


def test_step_tracking(rig):
    rig.start()
    start = rig.drv.q.copy()
    target = start + np.array([0.2, 0.2, 0.2, -0.2, 0.2, 0.2, 0.2])
    target = np.clip(target, arm.JOINT_LOWER + 0.01, arm.JOINT_UPPER - 0.01)
    res = rig.run(1000, command=target)          # 2 s
    err = np.abs(res[-1].q - target)
    assert np.max(err) < 0.01, err
    q = np.array([x.q for x in res])
    # no joint overshoots its step by more than 30 %
    over = np.max((q - start) / np.where(target == start, 1, target - start), axis=0)
    assert np.all(over < 1.3), over
    # half way there after 0.5 s on every joint (the reference ramps at the velocity limits)
    frac = (q[250] - start) / (target - start)
    assert np.all(frac > 0.5), frac


def _ramp_to(rig, goal, steps):
    start = np.clip(rig.drv.q, arm.JOINT_LOWER, arm.JOINT_UPPER)   # home rests just past the J4 stop value
    for k in range(1, steps + 1):
        s = k / steps
        s = s * s * (3 - 2 * s)
        ok, why = rig.drv.set_command(start + s * (goal - start), rig.t)
        assert ok, why
        rig.tick()


def test_smooth_trajectory_tracking(rig):
    rig.start()
    mid = np.array([0.3, -1.2, 0.3, 1.8, 0.3, 0.4, 0.3])
    _ramp_to(rig, mid, 2500)
    amp = np.array([0.25, 0.25, 0.3, 0.3, 0.4, 0.4, 0.5])
    f = 0.25                                  # peak speeds 0.39-0.79 rad/s: inside the velocity limits
    t0 = rig.t

    def traj(t):
        return mid + amp * np.sin(2 * np.pi * f * (t - t0))

    errs = []
    for _ in range(2000):                     # 4 s, one full period
        cmd = traj(rig.t)
        ok, why = rig.drv.set_command(cmd, rig.t)
        assert ok, why
        r = rig.tick()
        assert r.fresh
        errs.append(r.q - cmd)
    e = np.array(errs[250:])                  # after the start-up transient of the sine
    rms = np.sqrt(np.mean(e ** 2, axis=0))
    assert np.max(np.abs(e)) < 0.05, np.max(np.abs(e), axis=0)
    assert np.all(rms < 0.02), rms
    assert rig.sim.safety.mode == pr.SAFETY_ACTIVE


def test_torque_saturation_on_the_bus(model):
    # gains far too high for a small step: the PID output saturates; what is sent stays within the limits
    cfg = DriverConfig(wake_wait=0.4, kp=tuple(arm.KP * [10, 1, 1, 1, 1, 1, 1]))
    r = Rig(model, cfg=cfg)
    try:
        r.start()
        target = np.clip(r.drv.q, arm.JOINT_LOWER, arm.JOINT_UPPER) + np.array([0.1, 0, 0, 0, 0, 0, 0])
        assert r.drv.set_command(target, r.t)[0]
        peak = np.max([np.abs(x.effort) for x in r.run(100)], axis=0)
        lim = np.array(cfg.torque_limits)
        assert r.drv.fault is None
        # the sent effort is read back from the floored puck units: within a rounding step of the limits
        assert np.all(peak <= lim + 0.05)
        assert peak[0] > 0.9 * lim[0], peak       # J1: 10 × kp saturates at control_signal_limit = 25 N·m
        r.check_bus_clean()
    finally:
        r.close()
