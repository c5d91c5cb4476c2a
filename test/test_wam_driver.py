"""The WAM driver core against the simulated WAM (the python-can backend ``sim``), and against ``fake_wam`` on a
python-can ``virtual`` bus.

The Rig steps the driver and the simulated bus on one simulated clock (start-up included), so results do not
depend on this machine's speed or load.
Every test ends by checking the fake's violation log: the driver never sent an invalid or out-of-limit frame.
Sections (§) refer to the WAM CAN fact sheet (barrett-wam-can.md).
"""

import math
import threading
import time
import uuid

import can
import numpy as np
import pinocchio as pin
import pytest

from cts_ros.wam import arm, protocol as pr
from cts_ros.wam import sim as wamsim
from cts_ros.errors import ConfigureError
from cts_ros.wam.config import DriverConfig
from cts_ros.wam.driver import WamDriver

from conftest import ROOT, new_domain_id
from cts_ros.wam.bus import SimBus
from cts_ros.wam.simtime import SimClock

URDF = str(ROOT / "urdf" / "wam7.urdf")


@pytest.fixture(scope="module")
def model():
    return pin.buildModelFromUrdf(URDF)


class Rig:
    """The driver core on the simulated WAM bus (can_interface: sim), both on one simulated clock: start-up and
    every tick are stepped in simulated time, so nothing depends on this machine's speed or load."""

    def __init__(self, model, cfg=None, configure=True, **sim_kw):
        self.sim = wamsim.SimWam(model, **sim_kw)
        self.clock = SimClock(real_time=False)
        self.bus = SimBus(f"wam-drv-{uuid.uuid4().hex}", sim=self.sim, clock=self.clock.now)
        self.cfg = cfg or DriverConfig(wake_wait=0.4)
        self.drv = WamDriver(self.bus, self.cfg, model=model, clock=self.clock.now, sleep=self.clock.sleep)
        if configure:
            self.configure()

    @property
    def t(self) -> float:
        return self.clock.now()

    def configure(self):
        self.drv.configure()

    def start(self, activate=True):
        self.drv.start(self.t)
        self.run(5)
        if activate:
            assert self.sim.activate()
            self.run(self.cfg.status_poll_ticks * 2 + 1)   # the driver sees ACTIVE at its next status reads
            assert self.drv.active

    def tick(self):
        d, t = self.drv, self.t
        d.begin_tick(t)
        d.collect(None)
        r = d.end_tick(t)
        self.clock.advance(self.cfg.period)
        return r

    def run(self, n, command=None):
        out = []
        for k in range(n):
            if command is not None:
                ok, why = self.drv.set_command(command(self.t) if callable(command) else command, self.t)
                assert ok, why
            out.append(self.tick())
        return out

    def torque_frames(self):
        return [(t, f) for t, f in self.sim.received if len(f.data) == 8]

    def check_bus_clean(self):
        assert self.sim.violations == [], "\n".join(map(str, self.sim.violations[:10]))
        # every packed torque within the pucks' MT and below the safety module's TL2 (§3.2, §7.1)
        mt = [p.props["MT"] for p in self.sim.pucks.values()]
        for _, f in self.torque_frames():
            _, vals = pr.decode_packed_torques(f.data)
            group = pr.parse_id(f.arbitration_id).dst
            lims = mt[:4] if group == 1 else mt[4:] + [0]
            assert all(abs(v) <= min(l, arm.TL2_DEFAULT - 1) for v, l in zip(vals, lims)), (f, vals)

    def close(self):
        self.bus.shutdown()


@pytest.fixture
def rig(model):
    r = Rig(model)
    yield r
    r.check_bus_clean()
    r.close()


# --------------------------------------------------------------------------- configuration

# scalars that must be finite and > 0 (NaN compares false: a NaN timeout, step or factor would switch the
# watchdog, the jump check or the over-velocity fault off without a word)
_POSITIVE = ("command_timeout", "max_joint_step", "velocity_fault_factor", "reply_deadline", "n56",
             "velocity_filter_omega", "reply_timeout")
_NON_NEGATIVE = ("wake_wait", "wake_spacing", "safety_spacing")
_COUNTS = ("max_missed_ticks", "retries")
_VECTORS = ("kp", "ki", "kd", "control_signal_limit", "integrator_limit", "torque_limits", "velocity_limits",
            "joint_lower", "joint_upper", "home")


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
@pytest.mark.parametrize("name", ("rate_hz",) + _POSITIVE + _NON_NEGATIVE + _COUNTS +
                         ("status_poll_ticks", "ifault_on_define"))
def test_config_refuses_non_finite_scalars(name, bad):
    with pytest.raises(ValueError, match=f"^{name} must be finite") as e:
        DriverConfig(**{name: bad}).validate()
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("name", _POSITIVE + _COUNTS)
def test_config_refuses_zero_or_negative_scalars(name):
    for bad in (0.0, -1.0) if name in _POSITIVE else (0, -1):
        with pytest.raises(ValueError, match=f"^{name} must be "):
            DriverConfig(**{name: bad}).validate()


@pytest.mark.parametrize("name", _NON_NEGATIVE + ("status_poll_ticks", "ifault_on_define"))
def test_config_zero_is_allowed_where_meaningful(name):
    DriverConfig(**{name: 0}).validate()
    with pytest.raises(ValueError, match=f"^{name} must be >= 0"):
        DriverConfig(**{name: -1}).validate()


@pytest.mark.parametrize("name", _VECTORS)
def test_config_refuses_non_finite_joint_values(name):
    a = list(getattr(DriverConfig(), name))
    for bad in (float("nan"), float("inf")):
        v = list(a)
        v[3] = bad
        with pytest.raises(ValueError, match=f"^{name} has non-finite"):
            DriverConfig(**{name: tuple(v)}).validate()
    with pytest.raises(ValueError, match=f"^{name}: expected 7 values"):
        DriverConfig(**{name: tuple(a[:5])}).validate()


def test_config_other_bounds():
    for kw, msg in [({"reply_deadline": 1.5}, "reply_deadline must be <= 1"), ({"rate_hz": 2000.0}, "rate_hz"),
                    ({"kp": (-1.0,) * 7}, "kp must be >= 0"), ({"torque_limits": (0.0,) * 7}, "torque_limits"),
                    ({"max_missed_ticks": 2.5}, "max_missed_ticks must be an integer"),
                    ({"listen_only": "false"}, "listen_only must be true or false"),
                    ({"command_timeout": "0.3"}, "command_timeout must be a number"),
                    ({"joint_lower": tuple(arm.JOINT_UPPER)}, "joint_lower must be below"),
                    ({"puck_ids": (1, 2, 3, 4, 5, 6, 6)}, "puck_ids"), ({"safety_id": 40}, "safety_id")]:
        with pytest.raises(ValueError, match=msg):
            DriverConfig(**kw).validate()
    DriverConfig().validate()


# --------------------------------------------------------------------------- start-up

def test_startup_wakes_and_reads_pucks(rig):
    d, sim = rig.drv, rig.sim
    # §3.2: every puck woken (STAT 2), read as motor firmware VERS 175 with P = 48, T = 42
    assert all(p.stat == 2 for p in sim.pucks.values())
    assert (d.p_prop, d.t_prop) == (48, 42)
    assert [p.ipnm for p in d.pucks.values()] == arm.TYPICAL_IPNM.tolist()
    assert [p.cts for p in d.pucks.values()] == [4096] * 7
    assert [p.pidx for p in d.pucks.values()] == [1, 2, 3, 4, 1, 2, 3]
    assert d.safety_mode == pr.SAFETY_IDLE and d.safety_zero == 1 and d.tl2 == arm.TL2_DEFAULT
    # the measured pose is the simulated one (one count of quantisation)
    assert np.allclose(d.q, sim.q, atol=2e-4)
    # §3.2 step 6: group 4 set to IDLE
    assert any(f == pr.set_request(4, 8, 0, group=True) for _, f in sim.received)
    diag = d.diagnostics()
    assert diag["state"] == "CONFIGURED" and diag["safety_mode"] == "IDLE"
    # each puck woken once (§3.2 step 4)
    wakes = [t for t, f in sim.received if len(f.data) == 6 and f.data[0] == 0x85 and f.data[2] == 2]
    assert len(wakes) == 7


def test_configure_fails_on_silent_puck(model):
    r = Rig(model, configure=False, faults=wamsim.FaultInjection(silent={3}))
    try:
        with pytest.raises(ConfigureError, match="puck 3 is missing or silent"):
            r.configure()
        assert not r.drv.configured
        r.check_bus_clean()
    finally:
        r.close()


def test_configure_fails_without_safety_module(model):
    r = Rig(model, configure=False)
    try:
        r.sim.safety.stat = 0
        r.sim.safety.boot_done_at = 1e9      # never boots: behaves as a dead module
        with pytest.raises(ConfigureError, match="safety module 10"):
            r.configure()
    finally:
        r.close()


def test_configure_refuses_wrong_groups_then_fixes_them(model):
    specs = wamsim.default_pucks()
    specs[5].grpb = 1          # puck 6 in the lower torque group
    r = Rig(model, configure=False, pucks=specs)
    try:
        with pytest.raises(ConfigureError, match="puck 6 groups"):
            r.configure()
        r.drv.cfg.fix_groups = True
        r.configure()
        assert r.sim.pucks[6].props["GRPB"] == 2
        r.check_bus_clean()
    finally:
        r.close()


def test_configure_refuses_mixed_firmware(model):
    specs = wamsim.default_pucks()
    specs[2].vers = 55          # §2.3: P = 26, T = 9 on this old firmware
    r = Rig(model, configure=False, pucks=specs)
    try:
        with pytest.raises(ConfigureError, match="disagree"):
            r.configure()
    finally:
        r.close()


def test_old_firmware_uses_its_table(model):
    # all pucks and the safety module on VERS 55: the driver must use the old numbers (§2.3, §2.4)
    r = Rig(model, pucks=wamsim.default_pucks(vers=55), safety=wamsim.SafetySpec(vers=55))
    try:
        assert (r.drv.p_prop, r.drv.t_prop) == (26, 9)
        r.start()
        r.run(50)
        assert r.torque_frames() and all(f.data[0] == 0x89 for _, f in r.torque_frames())
        r.check_bus_clean()
    finally:
        r.close()


def test_unzeroed_arm(model):
    r = Rig(model, configure=False, safety=wamsim.SafetySpec(zero=0))
    try:
        with pytest.raises(ConfigureError, match="not zeroed"):
            r.configure()
        r.drv.cfg.define_home_if_unzeroed = True
        r.configure()
        # §3.2 step 8: P defined as the home pose in counts, then ZERO = 1
        assert r.sim.safety.props["ZERO"] == 1
        home = arm.Transmission().joint_to_counts(arm.HOME)
        assert np.abs(r.sim.counts() - home).max() <= 60   # the arm drifted a little on its stops since
        r.check_bus_clean()                                # includes the 10 ms spacing to ID 10
    finally:
        r.close()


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


def _driven_trajectory(model, tick_delay: float) -> tuple[np.ndarray, np.ndarray]:
    """The driver on the simulated WAM, as the wam_driver node runs it in simulate mode (simulated clock, paced
    to real time), tracking one fixed command stream: J2 eased in to 0.45 rad/s, J5 back and forth. Every tick
    is held up ``tick_delay`` wall seconds (a slow or busy host). Returns (simulated times, measured joints)."""
    clock = SimClock(real_time=True)
    sim = wamsim.SimWam(model)
    bus = SimBus(f"wam-speed-{uuid.uuid4().hex}", sim=sim, clock=clock.now)
    cfg = DriverConfig(wake_wait=0.4)
    drv = WamDriver(bus, cfg, model=model, clock=clock.now, sleep=clock.sleep)
    ts, qs = [], []
    try:
        drv.configure()
        drv.start(clock.now())
        start = None
        for k in range(400):
            if k == 5:
                assert sim.activate()
            if k == 60:
                assert drv.active
                start = np.clip(drv.q, arm.JOINT_LOWER + 0.05, arm.JOINT_UPPER - 0.05)
            if start is not None:
                s = (k - 60) * cfg.period
                cmd = start.copy()
                cmd[1] += 0.45 * (s * s / 0.4 if s < 0.2 else s - 0.1)
                cmd[4] += 0.05 * math.sin(8.0 * s)
                ok, why = drv.set_command(cmd, clock.now())
                assert ok, why
            if tick_delay:
                time.sleep(tick_delay)
            res = drv.tick(clock.now())
            assert drv.fault is None, drv.fault
            ts.append(clock.now())
            qs.append(res.q)
            clock.advance(cfg.period)
    finally:
        bus.shutdown()
    return np.array(ts), np.array(qs)


def test_simulated_trajectory_does_not_depend_on_host_speed(model):
    """The same command stream through the driver and the simulated WAM twice: once at real time, once with every
    tick held up 3 periods in wall time (a host 4x too slow). Indexed by simulated time, the joint trajectories
    are identical, bit for bit: the simulation is the clock."""
    t_fast, q_fast = _driven_trajectory(model, 0.0)
    t_slow, q_slow = _driven_trajectory(model, 3 * DriverConfig().period)
    assert np.array_equal(t_fast, t_slow)
    assert np.abs(q_fast[-1] - q_fast[60]).max() > 0.1      # the arm did move (J2 ~0.13 rad)
    assert np.array_equal(q_fast, q_slow), np.abs(q_fast - q_slow).max()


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


# --------------------------------------------------------------------------- real time

def test_realtime_threads(model):
    """Driver loop and fake each in their own thread on wall-clock time (no timing asserted)."""
    chan = f"wam-rt-{uuid.uuid4().hex}"
    sim = wamsim.SimWam(model)
    fake = wamsim.FakeWam(can.Bus(interface="virtual", channel=chan), sim)
    bus = can.Bus(interface="virtual", channel=chan)
    cfg = DriverConfig(wake_wait=0.4, reply_timeout=0.5, max_missed_ticks=100)   # tolerant: this machine may be busy
    r = type("R", (), {})()
    r.cfg, r.sim, r.fake = cfg, sim, fake
    r.drv = WamDriver(bus, cfg, model=model)
    try:
        r.fake.start()
        r.drv.configure()
        r.drv.start()
        stop = threading.Event()
        results = []

        def loop():
            period = r.cfg.period
            nxt = time.monotonic()
            while not stop.is_set():
                results.append(r.drv.tick())
                nxt += period
                time.sleep(max(0.0, nxt - time.monotonic()))

        th = threading.Thread(target=loop, daemon=True)
        th.start()
        _wait_for(lambda: len(results) >= 100, 60.0)     # events, not wall-clock windows: a slow host only waits
        r.sim.activate()
        _wait_for(lambda: sum(x.fresh for x in results) >= 200, 120.0)
        stop.set()
        th.join(5.0)
        r.fake.stop()
        assert sum(x.fresh for x in results) > 50
        assert r.sim.position_requests > 50
        assert sim.violations == [], "\n".join(map(str, sim.violations[:10]))
    finally:
        fake.stop()
        bus.shutdown()
        fake.bus.shutdown()


def _wait_for(cond, timeout: float, step: float = 0.02) -> bool:
    """Poll ``cond`` until it holds or ``timeout`` wall seconds pass (a slow host waits longer, never fails sooner)."""
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            return False
        time.sleep(step)
    return True


def _configure_when_up(drv, timeout: float = 120.0) -> None:
    """Configure once the fake answers (its model load takes a while on a slow host)."""
    end = time.monotonic() + timeout
    while True:
        try:
            drv.configure()
            return
        except ConfigureError:
            if time.monotonic() > end:
                raise


def _ticks_in_real_time(drv, n: int) -> int:
    """n ticks at the driver's rate on the wall clock; returns how many were fresh."""
    nxt, fresh = time.monotonic(), 0
    for _ in range(n):
        fresh += drv.tick().fresh
        nxt += drv.cfg.period
        time.sleep(max(0.0, nxt - time.monotonic()))
    return fresh


# --------------------------------------------------------------------------- fake_wam as a program

def test_fake_wam_refuses_a_bus_where_pucks_already_answer(model, capsys):
    """A simulator must never answer on the same IDs as a real arm's pucks: fake_wam listens, asks a STAT get, and
    refuses to start (exit 2, one line) where anything answers as a puck or the safety module; on a quiet bus the
    same check passes."""
    from cts_ros.nodes import fake_wam

    quiet = can.Bus(interface="virtual", channel=f"wam-quiet-{uuid.uuid4().hex}")
    try:
        assert fake_wam.bus_taken(quiet, listen=0.2) is None
    finally:
        quiet.shutdown()
    chan = f"wam-taken-{uuid.uuid4().hex}"
    other = wamsim.FakeWam(can.Bus(interface="virtual", channel=chan), wamsim.SimWam(model))   # the "real arm"
    other.start()
    try:
        rc = fake_wam.main(["--interface", "virtual", "--channel", chan, "--duration", "5"])
    finally:
        other.stop()
        other.bus.shutdown()
    cap = capsys.readouterr()
    err = cap.err
    assert rc == 2, err
    assert "refusing to start" in err and "already answers on this bus" in err, err
    assert "fake_wam: ready" not in cap.out
    assert other.sim.position_requests == 0 and other.sim.violations == []   # it only asked STAT


def test_fake_wam_main_with_driver_core(model, tmp_path):
    """fake_wam's main() (python-can only) on a virtual channel, driven by the driver core in real time."""
    import json

    from cts_ros.nodes import fake_wam

    import os

    chan = f"wam-fake-main-{uuid.uuid4().hex}"
    rep = tmp_path / "report.json"
    r_fd, w_fd = os.pipe()
    stdin, commands = os.fdopen(r_fd, "r"), os.fdopen(w_fd, "w")
    # ended by "quit" on its stdin once the driver is done; --duration only as a last resort
    th = threading.Thread(target=fake_wam.main, kwargs=dict(argv=[
        "--interface", "virtual", "--channel", chan, "--duration", "600", "--activate-after", "1.2",
        "--boot-time", "0.1", "--stdin", "--report", str(rep)], stdin=stdin), daemon=True)
    th.start()
    bus = can.Bus(interface="virtual", channel=chan)
    drv = WamDriver(bus, DriverConfig(wake_wait=0.3, reply_timeout=0.5, max_missed_ticks=100), model=model)
    try:
        _configure_when_up(drv)
        drv.start()
        _ticks_in_real_time(drv, 200)
        drv.stop()
    finally:
        commands.write("quit\n")
        commands.flush()
        th.join(30.0)
        bus.shutdown()
        commands.close()
    summary = json.loads(rep.read_text())
    assert summary["violations"] == []
    assert summary["position_requests"] > 50 and summary["torque_frames"] > 100
    # per cycle: one DLC-1 request to 0x404, packed torques on 0x401/0x402 with DLC 8 (§9)
    ids = summary["frames_by_id_dlc"]
    assert ids["404/1"] == summary["position_requests"]
    assert ids["401/8"] == ids["402/8"] == summary["torque_frames"] // 2


def test_fake_wam_corrupt_flag_and_stdin_command(model, tmp_path):
    """fake_wam's --corrupt N and its stdin command ``corrupt N``: the driver core sees, counts and survives them."""
    import json
    import os

    from cts_ros.nodes import fake_wam

    chan = f"wam-fake-corrupt-{uuid.uuid4().hex}"
    rep = tmp_path / "report.json"
    r_fd, w_fd = os.pipe()
    stdin, commands = os.fdopen(r_fd, "r"), os.fdopen(w_fd, "w")
    th = threading.Thread(target=fake_wam.main, kwargs=dict(argv=[
        "--interface", "virtual", "--channel", chan, "--duration", "600", "--activate-after", "0.5",
        "--boot-time", "0.1", "--corrupt", "2", "--stdin", "--report", str(rep)], stdin=stdin), daemon=True)
    th.start()
    bus = can.Bus(interface="virtual", channel=chan)
    # the first two replies (puck 1's STAT) arrive corrupted: start-up reads them again
    drv = WamDriver(bus, DriverConfig(wake_wait=0.3, reply_timeout=0.3, max_missed_ticks=100), model=model)

    try:
        _configure_when_up(drv)
        drv.start()
        assert _ticks_in_real_time(drv, 250) > 20
        before = drv.diagnostics()
        assert before["corrupt_replies"] == 0
        commands.write("corrupt 3\n")
        commands.flush()

        def seen(d):
            return d["corrupt_replies"] + d["unexpected_frames"]

        for _ in range(40):      # until the fake's reader thread has taken the command and the three went out
            assert _ticks_in_real_time(drv, 50) > 20
            if seen(drv.diagnostics()) - seen(before) >= 3:
                break
        _ticks_in_real_time(drv, 50)
        after = drv.diagnostics()
        drv.stop()
        commands.write("quit\n")
        commands.flush()
    finally:
        th.join(30.0)
        bus.shutdown()
        commands.close()
    assert not th.is_alive()                       # "quit" on stdin ended it
    summary = json.loads(rep.read_text())
    assert summary["violations"] == []
    assert summary["corrupted_replies"] == 5       # 2 at start-up (--corrupt 2) + 3 on command
    # the three go to the next motor-puck replies: position replies cut to 2 bytes (counted as corrupt), or
    # puck 1's MODE reply to a status read with byte 1 != 0 (an unexpected frame)
    got = (after["corrupt_replies"] - before["corrupt_replies"]) + (after["unexpected_frames"] - before["unexpected_frames"])
    assert got == 3 and after["corrupt_replies"] >= 2, (before, after)
    assert drv.fault is None


# --------------------------------------------------------------------------- the ROS node

def _ros_env(offset):
    import os

    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(new_domain_id())     # 1..100: safe from ephemeral-port clashes
    # this checkout's code, wherever it is
    env["PYTHONPATH"] = str(ROOT) + (":" + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


class NodeProcess:
    def __init__(self, params, offset):
        import subprocess
        import sys

        self.env = _ros_env(offset)
        args = [sys.executable, "-m", "cts_ros.nodes.wam_driver", "--ros-args"]
        for k, v in params.items():
            args += ["-p", f"{k}:={v}"]
        self.proc = subprocess.Popen(args, env=self.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def stop(self):
        import signal

        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except Exception:  # noqa: BLE001
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.stdout.read()


def _probe(env, body):
    """Run ``body(node, spin)`` in a child process with its own rclpy and the test's DDS domain."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent('''
        import json, sys, time
        import rclpy
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        from std_srvs.srv import Trigger
        from diagnostic_msgs.msg import DiagnosticArray
        rclpy.init()
        node = Node("wam_probe")
        js, diag = [], []
        node.create_subscription(JointState, "joint_states", js.append, 50)
        node.create_subscription(DiagnosticArray, "/diagnostics", diag.append, 10)
        pub = node.create_publisher(Float64MultiArray, "joint_commands", 10)
        def spin(sec):
            t = time.time()
            while time.time() - t < sec:
                rclpy.spin_once(node, timeout_sec=0.02)
        out = {}
    ''') + textwrap.dedent(body) + '\nprint("RESULT " + json.dumps(out))\n'
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    line = [x for x in r.stdout.splitlines() if x.startswith("RESULT ")]
    assert line, r.stdout + r.stderr
    import json

    return json.loads(line[-1][7:])


def test_node_simulated_closed_loop():
    node = NodeProcess({"simulate": "true", "wake_wait": "0.3", "sim_activate_delay": "0.3",
                        "sim_heartbeat_timeout": "2.0"}, offset=1)
    try:
        out = _probe(node.env, '''
            t0 = time.time()
            while time.time() - t0 < 40 and not js:
                spin(0.1)
            spin(1.0)
            out["names"] = list(js[-1].name)
            q0 = list(js[-1].position)
            out["q0"] = q0
            # home rests on the stops, a hair past a limit where gravity pushes: clip into the driver's limits
            from cts_ros.wam import arm
            start = [float(min(max(q, l + 1e-3), h - 1e-3)) for q, l, h in zip(q0, arm.JOINT_LOWER, arm.JOINT_UPPER)]
            # ramp J1 by +0.2 rad over 1 s, at 100 Hz
            for k in range(1, 101):
                cmd = list(start); cmd[0] = start[0] + 0.2 * k / 100
                pub.publish(Float64MultiArray(data=cmd))
                spin(0.01)
            # hold it until the arm is there (simulated time: a slow host only takes longer)
            t1 = time.time()
            while time.time() - t1 < 120 and abs(js[-1].position[0] - cmd[0]) > 0.005:
                pub.publish(Float64MultiArray(data=cmd))
                spin(0.01)
            out["q_end"] = list(js[-1].position)
            out["effort"] = list(js[-1].effort)
            pub.publish(Float64MultiArray(data=[float("nan")] * 7))
            spin(0.2)
            def call(srv):
                cli = node.create_client(Trigger, srv)
                cli.wait_for_service(timeout_sec=5)
                fut = cli.call_async(Trigger.Request())
                t = time.time()
                while not fut.done() and time.time() - t < 5:
                    spin(0.05)
                return [fut.result().success, fut.result().message] if fut.done() else None
            out["hold"] = call("/wam_driver/hold")
            def driver_diag():
                return {kv.key: kv.value for s in diag[-1].status if s.name == "wam_driver: driver" for kv in s.values}
            def wait_diag(pred, timeout=120):
                # diagnostics come at 2 Hz of simulated time: wait for the one that shows it
                n0, t = len(diag), time.time()
                while time.time() - t < timeout and not (len(diag) > n0 and pred(driver_diag())):
                    spin(0.05)
            # latched: the commands are ignored until ~/release
            for k in range(20):
                pub.publish(Float64MultiArray(data=cmd))
                spin(0.02)
            wait_diag(lambda d: d.get("held") == "True" and int(d.get("commands_ignored_holding", 0)) > 0)
            out["diag_held"] = driver_diag()
            out["release"] = call("/wam_driver/release")
            for k in range(20):
                pub.publish(Float64MultiArray(data=cmd))
                spin(0.02)
            wait_diag(lambda d: d.get("held") == "False")
            st = {s.name: [int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else int(s.level), s.message,
                           {kv.key: kv.value for kv in s.values}] for s in diag[-1].status}
            out["diag"] = st
        ''')
    finally:
        log = node.stop()
    assert out["names"] == [f"wam_j{i}" for i in range(1, 8)], log
    assert abs(out["q_end"][0] - out["q0"][0] - 0.2) < 0.02, (out["q0"], out["q_end"], out["diag"], log[-3000:])
    assert abs(out["effort"][1]) > 5.0                         # gravity on J2
    assert out["hold"][0] and "holding" in out["hold"][1]
    held = out["diag_held"]
    assert held["held"] == "True" and int(held["commands_ignored_holding"]) > 0, held
    assert out["release"][0] and "released" in out["release"][1], out["release"]
    assert "holding: command ignored" in log
    drv = out["diag"]["wam_driver: driver"]
    assert drv[1] == "RUNNING" and drv[2]["rejected_commands"] != "0"
    # after the release the same commands are accepted again: nothing more refused
    assert drv[2]["held"] == "False" and drv[2]["rejected_commands"] == held["rejected_commands"], (held, drv[2])
    assert out["diag"]["wam_driver: safety module"][1] == "ACTIVE"
    assert "puck 7" in " ".join(out["diag"])
    assert "rejected" in log


def test_node_refuses_to_configure_with_a_nan_parameter():
    # simulate: true would configure and run; a NaN velocity_fault_factor would switch the over-velocity fault off
    node = NodeProcess({"simulate": "true", "wake_wait": "0.3", "velocity_fault_factor": ".nan"}, offset=3)
    try:
        node.proc.wait(60)
    finally:
        log = node.stop()
    assert node.proc.returncode == 1, log
    assert "bad parameter: velocity_fault_factor must be finite, got nan" in log, log
    assert "configure failed" in log


class InProcessNode:
    """The wam_driver node in this process (simulate: true), for what only its own objects show."""

    def __init__(self, monkeypatch, offset, **params):
        import rclpy
        from rclpy.lifecycle import TransitionCallbackReturn

        from cts_ros.nodes.wam_driver import WamDriverNode

        for k, v in _ros_env(offset).items():
            if k.startswith("ROS_"):
                monkeypatch.setenv(k, v)
        params = {"simulate": "true", "wake_wait": "0.3", "sim_activate_delay": "0.2",
                  "sim_heartbeat_timeout": "2.0", "autostart": "false", **params}
        args = ["--ros-args"] + [x for k, v in params.items() for x in ("-p", f"{k}:={v}")]
        rclpy.init(args=args)
        self.rclpy = rclpy
        self.node = WamDriverNode()
        assert self.node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert self.node.trigger_activate() == TransitionCallbackReturn.SUCCESS

    def wait(self, cond, timeout=20.0):
        t = time.monotonic()
        while not cond():
            assert time.monotonic() - t < timeout, "timed out"
            time.sleep(0.02)

    def close(self):
        n = self.node
        try:
            n._stop_loop()
            if n.core is not None:
                n.core.stop()
            n._close_bus()
            n.destroy_node()
        finally:
            self.rclpy.try_shutdown()


def test_node_loop_exception_latches_a_fault(monkeypatch, capfd):
    # an exception in the loop thread (here: publishing on a publisher destroyed under it, as at shutdown) must
    # not end the loop silently with the pucks on their last torque: it trips the driver's fault
    h = InProcessNode(monkeypatch, offset=4)
    try:
        n = h.node
        h.wait(lambda: n.core.active and n.js_published > 50)
        sim = n.sim
        assert all(p.props["MODE"] == 2 for p in sim.pucks.values())
        n.destroy_publisher(n.js_pub)
        h.wait(lambda: n.core.fault is not None)
        assert n.core.fault.startswith("loop exception: ") and "Destroyable" in n.core.fault, n.core.fault
        time.sleep(0.3)
        published = n.js_published
        time.sleep(0.3)
        assert n.js_published == published                          # no fresh joint states any more
        assert n._loop is not None and n._loop.is_alive()          # the loop runs on, faulted
        assert n.fault_stamp is not None
        # zero torque, pucks idle: what the fault path sends (the simulated arm shows it)
        assert all(p.props["MODE"] == 0 for p in sim.pucks.values())
        assert np.all(sim.motor_torque() == 0)
        st = {s.name: s for s in n.diagnostics_msg().status}["wam_driver: driver"]
        level = int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else int(st.level)
        assert level == 2 and st.message == n.core.fault                   # DiagnosticStatus.ERROR
        vals = {kv.key: kv.value for kv in st.values}
        assert vals["state"] == "FAULT" and int(vals["loop_exceptions"]) >= 1
    finally:
        h.close()
    err = capfd.readouterr()
    log = err.out + err.err
    assert log.count("unexpected exception in the control loop") == 1, log[-3000:]
    assert "Traceback (most recent call last)" in log


def test_node_configure_fails_with_reason_without_bus():
    # socketcan on a channel that does not exist: configure fails, the process says why and exits non-zero
    node = NodeProcess({"can_interface": "socketcan", "can_channel": "nosuchcan9"}, offset=2)
    try:
        node.proc.wait(60)
    finally:
        log = node.stop()
    assert node.proc.returncode == 1
    assert "configure failed" in log
