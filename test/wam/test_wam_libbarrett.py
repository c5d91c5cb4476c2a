"""Where the driver follows libbarrett's behaviour (issue 10, item 7), against the simulated pucks.

The reply deadline comes from the protocol's bus timing; late replies are counted and never turn into a velocity
spike; a count more than one tick old never feeds a torque; the safety module's limits and IFAULT at connection;
the heartbeat kept after a fault and while the driver is not running; the velocity filter's discretisation; the
wrist recognised by POLES. Sections (§) refer to the WAM CAN fact sheet (barrett-wam-can.md).
"""

import numpy as np
import pytest

from cts_ros.errors import ConfigureError
from cts_ros.wam import arm, protocol as pr, timing
from cts_ros.wam import sim as wamsim
from cts_ros.wam.config import DriverConfig
from wam_rig import Rig, model_fixture, rig_fixture  # noqa: F401 - the fixtures model and rig


def _cfg(**kw):
    return DriverConfig(wake_wait=0.4, **kw)


# --------------------------------------------------------------------------- the reply deadline (§9)

def test_cycle_timing_is_the_fact_sheets_section_9():
    # request + 7 replies (DLC 3) + 2 torque frames: 774 bits nominal, 930 worst case (§9), at 1 Mbit/s
    nominal, worst = timing.cycle_timing(worst_case=False), timing.cycle_timing()
    assert nominal.request + nominal.replies + nominal.torques == pytest.approx(774e-6)
    assert worst.request + worst.replies + worst.torques == pytest.approx(930e-6)
    # the deadline is the worst-case reply window (the status read included) plus the host's margin, at any
    # rate that leaves room for the torques: not a fraction of the period
    d500, w500 = timing.reply_deadline(1 / 500)
    d250, _ = timing.reply_deadline(1 / 250)
    assert d500 == d250 == pytest.approx(worst.reply_window + timing.DEFAULT_REPLY_MARGIN) and not w500
    assert worst.reply_window == pytest.approx((65 + 75 + 65 + 115 + 7 * 85) * 1e-6)
    assert timing.reply_deadline(1 / 500, position_dlc=6)[0] > d500          # joint encoders: longer replies
    d1k, w1k = timing.reply_deadline(1 / 1000)
    assert "leaves no margin" in w1k and d1k == pytest.approx(1e-3 - worst.torques)


def test_driver_takes_its_deadline_from_the_protocol(model):
    for rate in (250.0, 500.0):
        r = Rig(model, cfg=_cfg(rate_hz=rate))
        d = r.drv.diagnostics()
        assert d["reply_deadline_from"] == "protocol" and d["position_dlc"] == 3
        assert r.drv.reply_deadline_s == pytest.approx(timing.reply_deadline(1 / rate)[0])
        r.close()
    r = Rig(model, pucks=wamsim.default_pucks(joint_encoders=True))
    assert r.drv.position_dlc == 6 and r.drv.reply_deadline_s == pytest.approx(timing.reply_deadline(0.002, 6)[0])
    r.close()
    r = Rig(model, cfg=_cfg(reply_deadline=0.25))              # the old way, as an explicit override
    assert r.drv.reply_deadline_s == pytest.approx(0.25 * 0.002)
    assert r.drv.diagnostics()["reply_deadline_from"] == "reply_deadline x period"
    r.close()


def test_simulated_replies_take_the_wires_time(model):
    # §9: the request's 55 bits, the pucks' turnaround (§4: about 75 us), then seven 71-bit replies back to back,
    # lowest ID first (arbitration)
    sim = wamsim.SimWam(model)
    for p in sim.pucks.values():
        p.stat = 2
    t0 = 1.0
    out = sim.handle(pr.position_request(48, pr.GROUP_WAM), t0)
    ids = [f.arbitration_id for _, f in out]
    assert ids == [pr.position_reply_id(i) for i in range(1, 8)]
    due = [d - t0 for d, _ in out]
    assert due[0] == pytest.approx(55e-6 + 75e-6 + 71e-6)
    assert np.allclose(np.diff(due), 71e-6)
    assert due[-1] < timing.cycle_timing().reply_window      # within the protocol's worst case


@pytest.mark.parametrize("rate", [500.0, 1000.0])
def test_replies_on_time_at_the_protocols_timing(model, rate):
    r = Rig(model, cfg=_cfg(rate_hz=rate))
    try:
        r.start()
        r.run(300)
        d = r.drv.diagnostics()
        assert d["missed_replies"] == 0 and d["late_replies"] == 0 and r.drv.fault is None, d
        assert d["extrapolated_ticks"] == 0 and d["resent_torques"] == 0
        r.check_bus_clean()
    finally:
        r.close()


# --------------------------------------------------------------------------- late and missing replies

def _moving(r, n, speed=0.2):
    """n ticks commanding J1 to move at ``speed`` rad/s; returns (driver v, simulated v) of J1 per tick."""
    q0 = np.clip(r.drv.q.copy(), arm.JOINT_LOWER, arm.JOINT_UPPER)
    t0 = r.t
    out = []
    for _ in range(n):
        cmd = q0.copy()
        cmd[0] += speed * (r.t - t0)
        ok, why = r.drv.set_command(cmd, r.t)
        assert ok, why
        res = r.tick()
        out.append((res.v[0], r.sim.v[0]))
    return np.array(out)


def test_late_replies_are_counted_and_make_no_velocity_spike(model):
    r = Rig(model)
    try:
        r.start()
        _moving(r, 300)
        # one tick's replies come 1.1 ms late: after the deadline, before the next request
        r.sim.faults.delay = 1.1e-3
        r.tick()
        r.sim.faults.delay = 0.0
        v = _moving(r, 50)
        d = r.drv.diagnostics()
        assert d["late_replies"] == 7 and d["missed_replies"] == 7 and r.drv.fault is None, d
        assert d["extrapolated_ticks"] == 1 and d["resent_torques"] == 0
        # the estimate follows the arm: the late counts are differentiated over their own request's time
        assert np.max(np.abs(v[:, 0] - v[:, 1])) < 0.05, v[:10]
        # every reply late for a while: each count is one tick old, moved on by its rate; never a fault
        r.sim.faults.delay = 1.1e-3
        v = _moving(r, 200)
        d = r.drv.diagnostics()
        assert r.drv.fault is None and d["late_replies"] >= 7 * 199 and d["resent_torques"] == 0, d
        assert np.max(np.abs(v[20:, 0] - v[20:, 1])) < 0.05
        r.check_bus_clean()
    finally:
        r.close()


def test_a_count_older_than_one_tick_never_feeds_a_torque(model):
    r = Rig(model)
    try:
        r.start()
        _moving(r, 100)
        n0 = len(r.torque_frames())
        r.sim.faults.silent = {3}
        r.run(4)                                  # puck 3 silent for 4 ticks (max_missed_ticks 5: no fault yet)
        r.sim.faults.silent = set()
        frames = [f for _, f in r.torque_frames()[n0:]]
        d = r.drv.diagnostics()
        assert r.drv.fault is None and d["extrapolated_ticks"] == 1 and d["resent_torques"] == 3, d
        # ticks 2-4: the torque of tick 1 (computed from puck 3's count one tick old) again, unchanged
        ticks = [frames[i:i + 2] for i in range(0, 8, 2)]
        assert ticks[1] == ticks[2] == ticks[3] == ticks[0]
        r.run(50)
        assert r.drv.fault is None and r.drv.diagnostics()["resent_torques"] == 3
        r.sim.faults.silent = {3}
        r.run(r.cfg.max_missed_ticks)
        assert r.drv.fault and "puck 3 missed 5" in r.drv.fault
        r.check_bus_clean()
    finally:
        r.close()


# --------------------------------------------------------------------------- the safety module at connection

def test_connect_resets_the_safety_limits_and_sends_ifault(model):
    sim_kw = {}
    r = Rig(model, configure=False, **sim_kw)
    try:
        r.sim.safety.props.update(TL2=3000, TL1=2000, VL2=1000)   # what a previous program left
        r.configure()
        s = r.sim.safety.props
        assert (s["VL1"], s["VL2"], s["TL1"], s["TL2"]) == (arm.VL1_DEFAULT, arm.VL2_DEFAULT, arm.TL1_DEFAULT,
                                                            arm.TL2_DEFAULT)
        assert r.drv.tl2 == arm.TL2_DEFAULT and s["IFAULT"] == 5
        d = r.drv.diagnostics()
        assert d["safety_limits_reset"] and d["safety_ifault_sent"]
        r.check_bus_clean()                     # DEF then LOAD per limit, >= 10 ms apart (§7.1): no violation
    finally:
        r.close()
    for kw in ({"listen_only": True}, {"safety_reset_on_connect": False}):
        r = Rig(model, cfg=_cfg(**kw), configure=False)
        try:
            r.sim.safety.props.update(TL2=3000)
            r.configure()
            assert r.sim.safety.props["TL2"] == 3000 and r.sim.safety.props["IFAULT"] == 0
            assert r.drv.tl2 == 3000
        finally:
            r.close()


@pytest.mark.parametrize("reset", [True, False])
def test_ifault_lets_an_arm_moved_while_no_program_ran_start(model, reset):
    r = Rig(model, cfg=_cfg(safety_reset_on_connect=reset), configure=False)
    try:
        sim = r.sim
        for p in sim.pucks.values():
            p.stat = 2
        sim.handle(pr.position_request(48, pr.GROUP_WAM), 0.0)   # a previous program's last reading
        sim.q[0] += 0.6                                           # then the arm was turned by hand
        for p in sim.pucks.values():
            p.stat = 0
        r.configure()
        faulted = sim.safety.fields["VELOCITY"] == wamsim.PEN_FAULT
        assert faulted is not reset
        assert sim.activate() is reset          # a fault showing: Shift+Activate refused until Shift+Idle
        if reset:
            assert sim.ignored_faults >= 1
    finally:
        r.close()


# --------------------------------------------------------------------------- the heartbeat (§7.1)

def test_heartbeat_goes_on_after_a_driver_fault(rig):
    rig.start()
    rig.run(20)
    n0 = rig.sim.position_requests
    rig.drv.trip("a test fault")
    rig.run(200)                                # 0.4 s, four times the heartbeat timeout
    assert rig.sim.position_requests - n0 == 200
    assert rig.sim.safety.fields["HEARTBEAT"] == wamsim.PEN_SAFE
    assert all(p.props["MODE"] == 0 for p in rig.sim.pucks.values())     # idled by the driver
    # Shift+Idle, Shift+Activate while the driver is still faulted: it idles the pucks again, no torque is left on
    rig.sim.idle()
    assert rig.sim.activate()
    rig.run(5)
    assert all(p.props["MODE"] == 0 for p in rig.sim.pucks.values())
    assert rig.drv.diagnostics()["idled_uncontrolled"] >= 1 and rig.drv.fault == "a test fault"


def test_heartbeat_between_configure_and_activate(rig):
    n0 = rig.sim.position_requests
    rig.run(200)                                # configured, not started: positions only
    assert rig.sim.position_requests - n0 == 200 and not rig.torque_frames()
    assert rig.sim.activate()                   # Shift+Activate before the driver is active
    rig.run(3)
    assert all(p.props["MODE"] == 0 for p in rig.sim.pucks.values())    # idled within a few ticks
    assert rig.sim.safety.fields["HEARTBEAT"] == wamsim.PEN_SAFE
    rig.run(200)
    assert rig.sim.safety.fields["HEARTBEAT"] == wamsim.PEN_SAFE and not rig.torque_frames()
    rig.sim.idle()
    rig.start()                                 # now active; Shift+Activate again, and it controls
    assert rig.drv.active and rig.torque_frames()


# --------------------------------------------------------------------------- the velocity filter and the wrist

def test_velocity_filter_is_libbarretts_backward_euler(model):
    r = Rig(model, cfg=_cfg(listen_only=True))
    try:
        r.start(activate=False)
        r.run(10)
        alpha = 180.0 * 0.002 / (1 + 180.0 * 0.002)
        assert r.drv._alpha() == pytest.approx(alpha) and alpha == pytest.approx(0.2647, abs=1e-4)
        v, counts_prev = 0.0, r.drv.pucks[1].counts
        p2j = r.drv.tr.counts_to_joint([1, 0, 0, 0, 0, 0, 0])[0]
        for _ in range(60):
            r.sim.q[0] += 0.15 * 0.002          # J1 turned by hand at 0.15 rad/s
            r.sim.v[:] = 0.0
            res = r.tick()
            c = r.drv.pucks[1].counts
            v += alpha * (p2j * (c - counts_prev) / 0.002 - v)
            counts_prev = c
            assert res.v[0] == pytest.approx(v, rel=1e-9, abs=1e-12)
        assert v == pytest.approx(0.15, rel=0.05)
    finally:
        r.close()


@pytest.mark.parametrize("poles,why", [(6, None), (8, "Gimbals"), (12, "POLES = 12")])
def test_wrist_recognised_by_poles(model, poles, why):
    pucks = wamsim.default_pucks()
    pucks[6].poles = poles
    r = Rig(model, configure=False, pucks=pucks)
    try:
        if why is None:
            r.configure()
            assert r.drv.diagnostics()["puck7_poles"] == 6
        else:
            with pytest.raises(ConfigureError, match=why):
                r.configure()
    finally:
        r.close()
