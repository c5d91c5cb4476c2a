"""WAM arm data and unit conversions (sections of the Barrett WAM CAN fact sheet, barrett-wam-can.md,
cited)."""

import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from cts_ros.wam import arm


def test_j2mp_values_section_8_3():
    # §8.3: LB wam7w.conf j2mp rows = motors 1..7
    m = arm.j2mp()
    assert m[0, 0] == -42.0
    assert m[1, 1:3].tolist() == [28.25, -16.8155] and m[2, 1:3].tolist() == [-28.25, -16.8155]
    assert m[3, 3] == -18.0
    assert m[4, 4:6].tolist() == [9.7, -9.7] and m[5, 4:6].tolist() == [9.7, 9.7]
    assert m[6, 6] == -14.93
    assert np.count_nonzero(m) == 11


def test_j2mp_m2jp_identity_section_8_3():
    # §8.3: m2jp = j2mp^-1, for both wrist ratios
    for n56 in (arm.N56_LIBBARRETT, arm.N56_MANUAL):
        assert np.allclose(arm.j2mp(n56) @ arm.m2jp(n56), np.eye(7), atol=1e-12)
        assert np.allclose(arm.m2jp(n56) @ arm.j2mp(n56), np.eye(7), atol=1e-12)


def test_m2jp_derived_coefficients_section_8_3():
    # §8.3 derived: q1 = -0.0238095 m1; q2 = 0.0176991 (m2 - m3); q3 = -0.0297345 (m2 + m3); q4 = -0.0555556 m4;
    # q5 = 0.0515464 (m5 + m6); q6 = 0.0515464 (m6 - m5); q7 = -0.0669792 m7
    m = arm.M2JP
    assert m[0, 0] == pytest.approx(-0.0238095, abs=1e-7)
    assert m[1, 1] == pytest.approx(0.0176991, abs=1e-7) and m[1, 2] == pytest.approx(-0.0176991, abs=1e-7)
    assert m[2, 1] == pytest.approx(-0.0297345, abs=1e-7) and m[2, 2] == pytest.approx(-0.0297345, abs=1e-7)
    assert m[3, 3] == pytest.approx(-0.0555556, abs=1e-7)
    assert m[4, 4] == pytest.approx(0.0515464, abs=1e-7) and m[4, 5] == pytest.approx(0.0515464, abs=1e-7)
    assert m[5, 4] == pytest.approx(-0.0515464, abs=1e-7) and m[5, 5] == pytest.approx(0.0515464, abs=1e-7)
    assert m[6, 6] == pytest.approx(-0.0669792, abs=1e-7)


def test_wrist_ratio_selectable_section_8_3():
    # §8.3 ⚔: N5 = N6 = 9.7 (libbarrett) or 9.48 (manual, btclient)
    assert arm.j2mp(9.48)[4, 4] == 9.48 and arm.j2mp(9.48)[5, 5] == 9.48
    assert arm.j2mp(9.48)[0, 0] == -42.0


def test_limits_and_home_section_8_2():
    # §8.2: MAN Table 6 / autotension.conf; home from zerocal.conf
    assert arm.JOINT_UPPER.tolist() == [2.6, 2.0, 2.8, 3.1, 1.24, 1.6, 3.0]
    assert arm.JOINT_LOWER.tolist() == [-2.6, -2.0, -2.8, -0.9, -4.76, -1.6, -3.0]
    assert arm.HOME.tolist() == [0, -2.0, 0, 3.13, 0, 0, 0]
    # the home pose rests on the stops: J2 exactly at its lower stop, J4 (3.13) even 0.03 rad past the 3.1 value
    assert arm.HOME[1] == arm.JOINT_LOWER[1]
    assert arm.HOME[3] - arm.JOINT_UPPER[3] == pytest.approx(0.03)
    others = [0, 2, 4, 5, 6]
    assert np.all(arm.HOME[others] > arm.JOINT_LOWER[others]) and np.all(arm.HOME[others] < arm.JOINT_UPPER[others])


def test_gains_section_8_5():
    # §8.5: LB wam7w.conf joint_position_control
    assert arm.KP.tolist() == [900, 2500, 600, 500, 50, 50, 8]
    assert arm.KI.tolist() == [2.5, 5, 2, 0.5, 0.5, 0.5, 0.1]
    assert arm.KD.tolist() == [10, 20, 5, 2, 0.5, 0.5, 0.05]
    assert arm.CONTROL_SIGNAL_LIMIT.tolist() == [25, 20, 15, 15, 5, 5, 5]


def test_counts_motor_angle_section_4():
    # §4: motor angle = counts · 2π / CTS; 4096 counts = one motor revolution
    assert arm.counts_to_motor_angle(4096) == pytest.approx(2 * math.pi)
    assert arm.counts_to_motor_angle(-1024, 4096) == pytest.approx(-math.pi / 2)
    assert int(arm.motor_angle_to_counts(math.pi, 4096)) == 2048
    # §4 derived: the 22-bit range is +-512 motor revolutions at CTS 4096
    assert arm.counts_to_motor_angle(1 << 21) / (2 * math.pi) == pytest.approx(512)


@given(st.lists(st.floats(-3, 3), min_size=7, max_size=7))
def test_joint_counts_round_trip(q):
    tr = arm.Transmission()
    q = np.array(q)
    back = tr.counts_to_joint(tr.joint_to_counts(q))
    # one count is 2π/4096 motor rad; the smallest ratio (9.7) makes that < 2e-4 rad at the joint
    assert np.allclose(back, q, atol=2e-4)


def test_home_in_counts_section_8_3():
    # §8.3 / §4: home J2 = -2.0 rad drives motor 2 by 28.25·(-2.0) rad and motor 3 by -28.25·(-2.0)
    tr = arm.Transmission()
    c = tr.joint_to_counts(arm.HOME)
    assert c[1] == round(-56.5 * 4096 / (2 * math.pi))
    assert c[2] == -c[1]
    assert c[3] == round(-18.0 * 3.13 * 4096 / (2 * math.pi))


def test_joint_torque_to_motor_section_5():
    # §5: motor torque = j2mt · τ with j2mt = m2jpᵀ; a J1 torque of 42 N·m is -1 N·m at motor 1
    tm = arm.joint_torque_to_motor([42.0, 0, 0, 0, 0, 0, 0])
    assert tm[0] == pytest.approx(-1.0) and np.allclose(tm[1:], 0)
    # J2 torque splits over the shoulder differential's two motors
    tm = arm.joint_torque_to_motor([0, 10.0, 0, 0, 0, 0, 0])
    assert tm[1] == pytest.approx(10 * 0.0176991, rel=1e-5) and tm[2] == pytest.approx(-tm[1])


@given(st.lists(st.floats(-30, 30), min_size=7, max_size=7))
def test_torque_power_balance(tau):
    # joint power = motor power for any velocity: (m2jpᵀ τ) · (j2mp qd) = τ · qd
    tau = np.array(tau)
    qd = np.linspace(-1, 1, 7)
    tm = arm.joint_torque_to_motor(tau)
    assert float(tm @ arm.joint_to_motor(qd)) == pytest.approx(float(tau @ qd), abs=1e-9)
    assert np.allclose(arm.motor_torque_to_joint(tm), tau, atol=1e-9)


def test_puck_units_and_saturation_section_5():
    # §5: puck torque = motor N·m × IPNM, clamped to +-8191 and floored
    assert arm.motor_torque_to_puck([1.0], 2700).tolist() == [2700]
    assert arm.motor_torque_to_puck([0.5, -0.5], [2472, 2472]).tolist() == [1236, -1236]
    assert arm.motor_torque_to_puck([10.0, -10.0], 2700).tolist() == [8191, -8191]
    assert arm.motor_torque_to_puck([0.0001], 2700).tolist() == [0]
    assert arm.motor_torque_to_puck([-0.0001], 2700).tolist() == [-1]     # floor, as libbarrett
    # a per-puck limit (e.g. MT) caps harder than 8191
    assert arm.motor_torque_to_puck([1.0, -1.0], 2700, limit=[1600, 1600]).tolist() == [1600, -1600]
    assert arm.motor_torque_to_puck([10.0], 2700, limit=[20000]).tolist() == [8191]
    with pytest.raises(ValueError):
        arm.motor_torque_to_puck([float("nan")], 2700)


def test_transmission_chain_section_8_3():
    # §8.3: j2pt = diag(IPNM)·m2jpᵀ, p2jp = m2jp·diag(2π/CTS)
    tr = arm.Transmission(ipnm=[2700] * 7)
    units = tr.joint_torque_to_puck([42.0, 0, 0, 0, 0, 0, 0])
    assert units.tolist() == [-2700, 0, 0, 0, 0, 0, 0]
    assert np.allclose(tr.puck_to_joint_torque(units), [42.0, 0, 0, 0, 0, 0, 0])
    tr = arm.Transmission(puck_limit=np.array(arm.MT))
    assert abs(tr.joint_torque_to_puck([0, 0, 0, 0, 0, 0, 1000.0])[6]) == arm.MT[6]


@given(st.lists(st.integers(-(1 << 21), (1 << 21) - 1), min_size=7, max_size=7),
       st.lists(st.floats(-60.0, 60.0), min_size=7, max_size=7),
       st.sampled_from([arm.N56_LIBBARRETT, arm.N56_MANUAL]))
def test_transmission_list_variants_match_numpy(counts, tau, n56):
    # the driver's loop uses the list-in/list-out conversions: same values as the numpy ones (to the last bit or
    # two of the sums), the same clamped and floored puck units
    tr = arm.Transmission(cts=[4096, 4096, 4096, 4096, 4096, 4096, 4096], ipnm=arm.TYPICAL_IPNM, n56=n56,
                          puck_limit=np.array(arm.MT))
    assert np.allclose(tr.counts_to_joint_list(counts), tr.counts_to_joint(counts), rtol=0, atol=1e-12)
    units = tr.joint_torque_to_puck(tau)
    fast = tr.joint_torque_to_puck_list(tau)
    assert all(type(u) is int for u in fast)
    # a sum within an ulp of an integer may floor the other way: never more than one unit apart
    assert np.max(np.abs(np.array(fast) - units)) <= 1
    assert np.allclose(tr.puck_to_joint_torque_list(units.tolist()), tr.puck_to_joint_torque(units), rtol=0,
                       atol=1e-12)


def test_transmission_list_variants_saturate_and_reject_nan():
    tr = arm.Transmission(puck_limit=np.array(arm.MT))
    assert tr.joint_torque_to_puck_list([0, 0, 0, 0, 0, 0, 1000.0]) == tr.joint_torque_to_puck(
        [0, 0, 0, 0, 0, 0, 1000.0]).tolist()
    assert abs(tr.joint_torque_to_puck_list([0, 0, 0, 0, 0, 0, -1000.0])[6]) == arm.MT[6]
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ValueError):
            tr.joint_torque_to_puck_list([0, 0, bad, 0, 0, 0, 0])


def test_q412_velocity_section_7_1():
    # §7.1: VL in Q4.12 m/s; VL2 default 4096 = 1.0 m/s
    assert arm.velocity_limit_to_q412(1.0) == arm.VL2_DEFAULT
    assert arm.velocity_limit_to_q412(0.5) == arm.VL1_DEFAULT


def test_mt_and_ipnm_section_3_2_and_5():
    # §3.2 MT J1-3 4860, J4 4320, J5-6 3900; §5 OWD IPNM 2472/6105/21400; §2.3 CTS 4096
    assert arm.MT[:6].tolist() == [4860, 4860, 4860, 4320, 3900, 3900] and arm.MT[6] in (1370, 1600, 3200)
    assert arm.TYPICAL_IPNM.tolist() == [2472] * 4 + [6105] * 2 + [21400]
    assert arm.DEFAULT_CTS == 4096
