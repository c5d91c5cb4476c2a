"""The WAM driver's cycle against the simulated WAM: listen only, commands, hold, the watchdog and every fault.

The Rig (wam_rig.py) steps the driver and the simulated bus on one simulated clock (start-up included), so results
do not depend on this machine's speed or load; its fixture ends every test by checking the fake's violation log: the
driver never sent an invalid or out-of-limit frame. Sections (§) refer to the WAM CAN fact sheet (barrett-wam-can.md).
"""

import uuid

import can
import numpy as np
import pytest

from cts_ros.wam import arm, protocol as pr
from cts_ros.wam import sim as wamsim
from cts_ros.wam.config import DriverConfig
from cts_ros.wam.driver import WamDriver
from wam_rig import Rig, model_fixture, rig_fixture  # noqa: F401 - the fixtures model and rig


# --------------------------------------------------------------------------- listen only

def test_listen_only_never_sends_torque(model):
    r = Rig(model, cfg=DriverConfig(wake_wait=0.4, listen_only=True))
    try:
        n_before = len(r.sim.received)
        r.start(activate=False)
        r.sim.activate()
        res = r.run(200)
        assert all(x.fresh for x in res)
        assert np.allclose(res[-1].q, r.sim.q, atol=2e-4)
        sent = [f for _, f in list(r.sim.received)[n_before:]]
        assert not [f for f in sent if len(f.data) == 8]            # no torque frame, ever
        assert not [f for f in sent if len(f.data) in (4, 6)]       # no set at all
        assert not any(f == pr.set_request(4, 8, 0, group=True) for _, f in r.sim.received)
        ok, why = r.drv.set_command(r.drv.q, r.t)
        assert not ok and "listen_only" in why
        assert r.drv.diagnostics()["state"] == "LISTEN_ONLY"
        r.check_bus_clean()
    finally:
        r.close()


def test_listen_only_overvelocity_warns_instead_of_faulting(model):
    # the idled arm moved fast by hand while only listening: the driver sends no torque, so it must keep
    # publishing (and count the readings) rather than latch a fault that stops joint_states
    r = Rig(model, cfg=DriverConfig(wake_wait=0.4, listen_only=True))
    try:
        r.start(activate=False)
        r.run(20)
        res = []
        for _ in range(30):
            r.sim.v[6] = 8.0                    # someone spins the wrist
            res.append(r.tick())
        res += r.run(100)
        d = r.drv.diagnostics()
        assert r.drv.fault is None and d["state"] == "LISTEN_ONLY"
        assert all(x.fresh for x in res)
        assert d["overspeed_warnings"] > 0 and "joint 7 velocity" in d["last_overspeed"], d
        assert not r.torque_frames()
        r.check_bus_clean()
    finally:
        r.close()

# --------------------------------------------------------------------------- safety behaviour

def test_watchdog_holds_measured_position_not_stale_command(model):
    r = Rig(model, cfg=DriverConfig(wake_wait=0.4, command_timeout=0.1))
    try:
        r.start()
        start = np.clip(r.drv.q, arm.JOINT_LOWER, arm.JOINT_UPPER)
        target = start + np.array([0.2, 0, 0, 0, 0, 0, 0])
        ok, why = r.drv.set_command(target, r.t)
        assert ok, why
        r.run(60)                                  # 120 ms: the watchdog trips mid-move (ref ramps at 0.5 rad/s)
        assert r.drv.watchdog_tripped
        held = r.drv.target.copy()
        assert 0.01 < held[0] - start[0] < 0.15    # the measured position at the trip, not the command
        r.run(500)
        assert abs(r.drv.q[0] - held[0]) < 0.02 and abs(r.drv.q[0] - target[0]) > 0.04
        assert r.drv.diagnostics()["watchdog_hold"]
        # a new command ends the hold
        ok, _ = r.drv.set_command(target, r.t)
        assert ok and not r.drv.watchdog_tripped
        r.check_bus_clean()
    finally:
        r.close()


def test_hold_is_latched_until_release(rig):
    # ~/hold: the next joint command must not replace the held target; only release() (or stop/start) ends it
    rig.start()
    d = rig.drv
    msg = d.hold()
    assert msg.startswith("holding") and d.held
    held = d.target.copy()
    lo, hi = np.array(arm.JOINT_LOWER), np.array(arm.JOINT_UPPER)
    near = np.clip(held, lo + 0.1, hi - 0.1) + np.array([0.05, 0, 0, 0, 0, 0, 0])
    rejected0 = d.rejected
    for _ in range(100):
        ok, why = d.set_command(near, rig.t)
        assert not ok and why.startswith("holding: command ignored"), why
        rig.tick()
    assert np.array_equal(d.target, held)
    assert np.max(np.abs(rig.sim.q - held)) < 0.01                 # the arm stayed where it was held
    diag = d.diagnostics()
    assert diag["held"] is True and diag["commands_ignored_holding"] == 100
    assert d.rejected == rejected0 + 100
    ok, msg = d.release()
    assert ok and not d.held and d.diagnostics()["held"] is False
    # the next command is still checked against the current (held) target
    far = near + np.array([0.25, 0, 0, 0, 0, 0, 0])      # 0.30 rad from the held J1
    ok, why = d.set_command(far, rig.t)
    assert not ok and "max_joint_step" in why
    ok, why = d.set_command(near, rig.t)
    assert ok, why
    rig.run(200, command=near)
    assert abs(d.q[0] - near[0]) < 0.01
    assert d.release() == (True, "not holding")
    # deactivate/activate clears a hold too
    d.hold()
    assert d.held
    d.stop()
    assert not d.held
    d.hold()                    # not running: nothing to hold
    assert not d.held
    d.start(rig.t)
    assert not d.held and d.diagnostics()["commands_ignored_holding"] == 100
    ok, why = d.set_command(np.clip(d.q, lo, hi), rig.t)
    assert "holding" not in why


def test_rejected_commands_keep_holding(rig):
    rig.start()
    q = rig.drv.q.copy()
    ok_q = np.clip(q, arm.JOINT_LOWER, arm.JOINT_UPPER)
    bad = {
        "NaN": np.where(np.arange(7) == 2, np.nan, ok_q),
        "expected 7": ok_q[:6],
        "outside": ok_q + np.array([0, 0, 0, 0, 0, 0, 3.5]),
        "max_joint_step": ok_q + np.array([0.3, 0, 0, 0, 0, 0, 0]),
    }
    for why, cmd in bad.items():
        ok, reason = rig.drv.set_command(cmd, rig.t)
        assert not ok and why in reason, reason
        rig.run(10)
    assert rig.drv.rejected == 4
    assert np.max(np.abs(rig.drv.target - q)) < 1e-3
    rig.run(200)
    assert np.max(np.abs(rig.sim.q - q)) < 0.01
    assert rig.drv.fault is None


def test_silent_puck_faults_to_safe_state(rig):
    rig.start()
    rig.run(50)
    rig.sim.faults.silent = {5}
    res = rig.run(rig.cfg.max_missed_ticks + 5)
    d = rig.drv
    assert d.fault and "puck 5" in d.fault
    assert not res[-1].fresh
    # zero torque and idle pucks were sent, then nothing more
    last = [f for _, f in rig.torque_frames()][-2:]
    assert all(pr.decode_packed_torques(f.data)[1] == (0, 0, 0, 0) for f in last)
    assert all(p.props["MODE"] == 0 for p in rig.sim.pucks.values())
    assert not d.diagnostics()["arm_active"] and d.diagnostics()["puck1_mode"] == 0
    n = len(rig.torque_frames())
    rig.sim.faults.silent = set()
    rig.run(100)
    assert len(rig.torque_frames()) == n and d.fault     # latched: no recovery by itself
    assert d.diagnostics()["state"] == "FAULT"
    ok, why = d.set_command(np.clip(d.q, arm.JOINT_LOWER, arm.JOINT_UPPER), rig.t)
    assert not ok and "fault" in why
    # explicit deactivate/activate clears it; the pucks stay idle until the pendant re-activates
    d.stop()
    d.start(rig.t)
    rig.run(60)
    assert d.fault is None and not d.active
    rig.sim.idle()
    assert rig.sim.activate()
    rig.run(60)
    assert d.active


def test_position_jump_filter_does_not_latch(rig):
    # §4: a reading more than 1/4 motor revolution from the last is dropped once; a second one that agrees
    # with it is believed (the arm really moved, e.g. while the loop was slow)
    rig.start(activate=False)
    rig.run(5)
    p6 = rig.sim.pucks[6]
    p6.offset += 3000                       # puck 6 suddenly reads 3000 counts further on
    r1 = rig.tick()
    assert rig.drv.pucks[6].corrupt == 1 and not r1.fresh
    r2 = rig.tick()
    assert r2.fresh and rig.drv.pucks[6].counts == int(rig.sim.counts()[5])
    assert rig.drv.fault is None


def test_position_replies_decoded_as_the_codec_does():
    # every position reply the driver reads must give the codec's count (pr.decode_position, §4): random
    # payloads (bits 7-6 of byte 0 set or not, negative counts), both the 3- and the 6-byte form, and encoded
    # counts over the whole 22-bit range with every header; any other DLC is a corrupt reply, never a count
    import random

    rnd = random.Random(1234)
    chan = f"wam-decode-{uuid.uuid4().hex}"
    host, pucks = can.Bus(interface="virtual", channel=chan), can.Bus(interface="virtual", channel=chan)
    drv = WamDriver(host, DriverConfig())          # unconfigured: no jump filter between the readings
    seen = {"header_c0": 0, "negative": 0, 3: 0, 6: 0, "corrupt": 0}
    try:
        for k in range(6000):
            puck = rnd.randint(1, 7)
            if k % 3 == 0:
                counts = rnd.randint(pr.POSITION_MIN, pr.POSITION_MAX)
                sec = rnd.randint(pr.POSITION_MIN, pr.POSITION_MAX) if rnd.random() < 0.5 else None
                data = pr.encode_position(counts, sec, header=rnd.choice([0x00, 0x40, 0x80, 0xC0]))
            else:
                dlc = rnd.choice([3, 3, 6, 6, 0, 1, 2, 4, 5, 7, 8])
                data = bytes(rnd.randrange(256) for _ in range(dlc))
            pucks.send(pr.to_message(pr.Frame(pr.position_reply_id(puck), data)))
            before = drv.pucks[puck].corrupt
            drv._got = {}
            drv.collect(None)
            if len(data) in (3, 6):
                want = pr.decode_position(data)[0]
                assert drv._got == {puck: want}, (data.hex(), drv._got, want)
                seen[len(data)] += 1
                seen["negative"] += want < 0
                seen["header_c0"] += (data[0] & 0xC0) == 0xC0
            else:
                with pytest.raises(pr.ProtocolError):
                    pr.decode_position(data)
                assert drv._got == {} and drv.pucks[puck].corrupt == before + 1
                seen["corrupt"] += 1
    finally:
        host.shutdown()
        pucks.shutdown()
    assert min(seen.values()) > 300, seen


def test_bus_off_faults(rig):
    rig.start()
    rig.run(20)
    # SocketCAN reports bus-off as an error frame with class 0x40 in its ID
    rig.bus.deliver(can.Message(is_error_frame=True, arbitration_id=0x40, is_extended_id=False))
    rig.run(2)
    assert rig.drv.fault == "CAN bus-off"
    assert rig.drv.diagnostics()["bus"] == "bus-off"
    assert all(p.props["MODE"] == 0 for p in rig.sim.pucks.values())


def test_send_error_faults(rig):
    rig.start()
    rig.run(20)
    rig.bus.shutdown()            # the interface goes away under the driver
    rig.run(2)
    assert rig.drv.fault and "CAN" in rig.drv.fault and "error" in rig.drv.fault
    assert not rig.tick().fresh


def test_non_finite_torque_faults_instead_of_killing_the_loop(rig):
    rig.start()
    rig.run(20)
    rig.drv.pid.ref[2] = np.nan       # internal corruption (no input can do this: commands and gains are validated)
    r = rig.tick()                # must not raise: an exception here would end the node's loop thread
    assert not r.fresh and not r.sent_torque
    assert rig.drv.fault and "non-finite" in rig.drv.fault
    assert all(p.props["MODE"] == 0 for p in rig.sim.pucks.values())
    _, last = rig.torque_frames()[-1]
    assert list(pr.decode_packed_torques(last.data)[1]) == [0, 0, 0, 0]


def test_dropped_and_corrupt_replies_are_tolerated(model):
    r = Rig(model, faults=wamsim.FaultInjection(drop_fraction=0.05, seed=7))
    try:
        r.start()
        r.sim.faults.corrupt_next = 3
        res = r.run(500)
        d = r.drv.diagnostics()
        assert r.drv.fault is None
        assert d["missed_replies"] > 50 and d["corrupt_replies"] == 3
        assert 0.5 < np.mean([x.fresh for x in res]) < 0.9
        r.check_bus_clean()
    finally:
        r.close()


def test_puck_reset_faults(rig):
    rig.start()
    rig.run(20)
    rig.sim.reset_puck(2)
    rig.run(rig.cfg.max_missed_ticks + 2)
    assert rig.drv.fault and "puck 2" in rig.drv.fault


def test_estop_faults_and_reports_safety_state(rig):
    rig.start()
    rig.run(20)
    rig.sim.estop()
    rig.run(rig.cfg.max_missed_ticks + 2 * rig.cfg.status_poll_ticks + 2)
    d = rig.drv.diagnostics()
    assert d["state"] == "FAULT" and "all pucks silent" in d["fault"]
    assert d["safety_mode"] == "ESTOP"
    assert d["arm_active"] is False and d["puck1_mode"] == 0     # not the last values read before the fault
    # the pendant's Shift+Idle powers the pucks up again, in monitor firmware (STAT 0, §3.1, §7.2): they do not
    # answer position requests, so deactivate/activate is not enough ...
    rig.sim.idle()
    assert all(p.stat == 0 for p in rig.sim.pucks.values())
    rig.drv.stop()
    rig.drv.start(rig.t)
    rig.run(rig.cfg.max_missed_ticks + 2)
    assert "all pucks silent" in rig.drv.fault
    # ... a new configure (lifecycle cleanup + configure) wakes them, and the driver runs again
    rig.drv.stop()
    rig.configure()
    assert all(p.stat == 2 for p in rig.sim.pucks.values())
    rig.start()
    rig.run(50)
    assert rig.drv.fault is None and rig.drv.active


def test_overvelocity_is_caught(rig):
    # someone spins the wrist by hand (the safety module does not watch wrist motion, §7.1): the driver's
    # joint-velocity check faults and idles the pucks
    rig.start()
    rig.run(20)
    rig.sim.v[6] = 8.0
    rig.run(5)
    assert rig.drv.fault and "joint 7 velocity" in rig.drv.fault
    assert all(p.props["MODE"] == 0 for p in rig.sim.pucks.values())
    assert rig.sim.safety.mode == pr.SAFETY_ACTIVE    # the safety module saw nothing wrong


def test_preempted_tick_does_not_fake_an_overvelocity(model):
    """The node's loop thread can be preempted between the start of its tick and the position request (a
    busy 2-core machine, real-time threads of another process). The pucks sample when the request arrives,
    so the velocity estimate must use that instant. Here J2 moves at 0.45 rad/s (its limit 0.5, fault at 1.0)
    and one tick is held up 10 ms right after it starts: stamped at the tick's start, that sample would read
    ~6x the speed and fault the arm."""
    clock = {"t": 0.0, "preempt": 0.0}

    def now():
        t = clock["t"]
        clock["t"] += clock["preempt"]     # the thread loses the CPU right after this read
        clock["preempt"] = 0.0
        return t

    r = Rig(model)
    try:
        clock["t"] = r.t
        r.drv.clock = now
        r.bus.clock = lambda: clock["t"]       # a puck answers (and samples) at the instant the request arrives
        r.drv.start(r.t)
        for _ in range(5):
            r.drv.tick()
            clock["t"] += r.cfg.period
        assert r.sim.activate()
        for _ in range(r.cfg.status_poll_ticks * 2 + 1):   # the driver sees ACTIVE at its next status reads
            r.drv.tick()
            clock["t"] += r.cfg.period
        assert r.drv.active
        start = np.clip(r.drv.q, arm.JOINT_LOWER + 0.01, arm.JOINT_UPPER - 0.01)
        cmd = start.copy()
        vmax = []
        for k in range(1000):                          # 2 s: J2 at a steady 0.45 rad/s
            if k < 100:
                cmd[1] = start[1] + 0.45 * r.cfg.period * k * k / 200.0   # ease in over 0.2 s
            else:
                cmd[1] += 0.45 * r.cfg.period
            ok, why = r.drv.set_command(cmd, clock["t"])
            assert ok, why
            if k == 800:
                clock["preempt"] = 0.010
            res = r.drv.tick()
            assert r.drv.fault is None, r.drv.fault
            vmax.append(abs(float(res.v[1])) if k >= 700 else 0.0)
            clock["t"] += r.cfg.period
        assert 0.35 < vmax[799] < 0.55, vmax[799]     # steady before the preempted tick
        assert max(vmax) < 0.6, max(vmax)              # and no spike from it
    finally:
        r.close()
