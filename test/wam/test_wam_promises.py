"""What the README promises of the driver on a real arm, against the simulated pucks (issue 10, item 7).

The safety module idling the arm mid-run (a heartbeat loss, a torque fault) is not a driver fault; listen_only
still latches a fault on a silent puck or a bus error; a failing receive is the ``CAN receive error`` fault; the
PID's reference never moves faster than ``velocity_limits``, however irregular the ticks. Sections (§) refer to the
WAM CAN fact sheet (barrett-wam-can.md).
"""

import can
import numpy as np
import pytest

from cts_ros.wam import arm
from cts_ros.wam import sim as wamsim
from cts_ros.wam.config import DriverConfig
from wam_rig import Rig, model_fixture, rig_fixture  # noqa: F401 - the fixtures model and rig


def _hold_cmd(r):
    return np.clip(r.drv.q, arm.JOINT_LOWER, arm.JOINT_UPPER)


def _idled_mid_run_then_resumed(r, idle):
    """Run, let the safety module idle the arm (``idle(r)``), check the driver stays RUNNING with fresh states and
    refuses commands, then Shift+Idle, Shift+Activate: it holds where the arm is and takes commands again."""
    r.start()
    r.run(50, command=lambda t: _hold_cmd(r))
    idle(r)
    assert r.sim.safety.mode == 1                       # the module idled the arm (§7.2)
    res = r.run(2 * r.cfg.status_poll_ticks + 2)       # the driver reads the safety MODE every 50 ticks
    d = r.drv.diagnostics()
    assert r.drv.fault is None and d["state"] == "RUNNING" and not d["arm_active"], d
    assert all(x.fresh for x in res[-10:])              # joint states keep coming
    ok, why = r.drv.set_command(_hold_cmd(r), r.t)
    assert not ok and "Shift+Activate" in why
    r.sim.idle()                                        # Shift+Idle clears the fault; Shift+Activate
    assert r.sim.activate()
    r.run(2 * r.cfg.status_poll_ticks + 2)
    assert r.drv.active
    q = r.drv.q.copy()
    r.run(250)
    assert np.max(np.abs(r.drv.q - q)) < 0.01          # holding the measured position
    assert r.drv.set_command(_hold_cmd(r), r.t)[0]
    assert r.drv.fault is None


def test_heartbeat_loss_idles_the_arm_not_the_driver(model):
    r = Rig(model)
    try:
        def stall(r):
            # the host stalls for 150 ms (no position request): the module's heartbeat check idles the arm (§7.1)
            r.clock.advance(0.15)
            r.sim.advance_to(r.t)
            assert r.sim.safety.fields["HEARTBEAT"] == wamsim.PEN_FAULT
        _idled_mid_run_then_resumed(r, stall)
        r.check_bus_clean()
    finally:
        r.close()


def test_torque_fault_idles_the_arm_not_the_driver(model):
    r = Rig(model)
    try:
        def over_tl2(r):
            # someone lowers TL2 below the gravity torque the driver sends: the module's torque check (§7.1)
            tl2 = r.sim.safety.props["TL2"]
            r.sim.safety.props["TL2"] = 100
            r.run(2)
            r.sim.safety.props["TL2"] = tl2
            assert r.sim.safety.fields["TORQUE"] == wamsim.PEN_FAULT
        _idled_mid_run_then_resumed(r, over_tl2)
    finally:
        r.close()


@pytest.mark.parametrize("how", ["silent puck", "bus-off", "receive error"])
def test_listen_only_still_latches_a_fault(model, how):
    r = Rig(model, cfg=DriverConfig(wake_wait=0.4, listen_only=True))
    try:
        r.start(activate=False)
        r.run(20)
        n_sets = len([f for _, f in r.sim.received if len(f.data) in (4, 6)])    # start-up's wake-ups
        if how == "silent puck":
            r.sim.faults.silent = {4}
            r.run(r.cfg.max_missed_ticks + 1)
            want = "puck 4 missed"
        elif how == "bus-off":
            r.bus.deliver(can.Message(is_error_frame=True, arbitration_id=0x40, is_extended_id=False))
            r.run(2)
            want = "CAN bus-off"
        else:
            _failing_recv(r)
            r.run(2)
            want = "CAN receive error"
        d = r.drv.diagnostics()
        assert r.drv.fault and r.drv.fault.startswith(want) and d["state"] == "FAULT", d
        assert not r.tick().fresh                       # no joint states after it
        assert not r.torque_frames()                    # and still nothing sent but requests
        assert len([f for _, f in r.sim.received if len(f.data) in (4, 6)]) == n_sets   # no set since
    finally:
        r.close()


def _failing_recv(r):
    """The CAN interface starts failing its reads (python-can raises, as socketcan does on a dead adapter)."""
    real = r.bus.recv

    def recv(timeout=None):
        raise can.CanOperationError("Failed to receive: [Errno 100] Network is down")
    r.bus.recv = recv
    return real


def test_can_receive_error_faults_to_safe_state(rig):
    rig.start()
    rig.run(20)
    _failing_recv(rig)
    rig.run(2)
    d = rig.drv.diagnostics()
    assert rig.drv.fault == "CAN receive error: Failed to receive: [Errno 100] Network is down", d
    assert d["bus"].startswith("receive error") and d["state"] == "FAULT"
    assert all(p.props["MODE"] == 0 for p in rig.sim.pucks.values())      # the pucks idled
    assert not rig.tick().fresh


def test_reference_never_moves_faster_than_velocity_limits(model):
    # an upper bound, tick by tick: |ref step| <= velocity_limits x the time that really passed, with late and
    # early ticks (a late tick's successor comes early) and targets far off on every joint. The reference reverses
    # at full speed; the arm's PID then overshoots it past 2 x the limit (a velocity fault, which is not what this
    # test is about: the factor is raised)
    r = Rig(model, cfg=DriverConfig(wake_wait=0.4, velocity_fault_factor=5.0))
    try:
        r.start()
        vl = np.asarray(r.cfg.velocity_limits)
        rng = np.random.default_rng(3)
        d = r.drv
        prev_ref, prev_t, worst = None, None, 0.0
        for k in range(600):
            gap = (0.0032, 0.0008, 0.002, 0.0029, 0.0011)[k % 5]      # irregular: a late tick, then an early one
            r.clock.advance(gap)
            t = r.t
            tgt = np.clip(d.q + rng.uniform(-0.24, 0.24, 7), arm.JOINT_LOWER, arm.JOINT_UPPER)
            if k % 25 == 0:
                d.set_command(tgt, t)       # may be refused (max_joint_step from the moving target): fine
            d.begin_tick(t)
            d.collect(t + d.reply_deadline_s)
            d.end_tick(t)
            ref = d.pid.ref.copy()
            if prev_ref is not None:
                ratio = np.abs(ref - prev_ref) / (vl * (t - prev_t))
                worst = max(worst, float(np.max(ratio)))
            prev_ref, prev_t = ref, t
        assert d.fault is None
        assert worst <= 1.0 + 1e-9, worst
        assert worst > 0.9                  # it did move at the limit, so the bound was tested
    finally:
        r.close()
