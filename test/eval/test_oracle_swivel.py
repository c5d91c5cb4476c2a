"""The oracle's parametrisation of the WAM's self-motion manifold by the elbow's swivel angle."""
import numpy as np
import pinocchio as pin
import pytest

from cts_ros.core.scenario import load_scenario
from cts_ros.core.trajectory import error_norms
from cts_ros.eval._oracle_swivel import ELBOW_JOINT, WRIST_JOINT, SwivelIK


def test_wrist_centre_is_fixed_by_the_tip_pose():
    sc = load_scenario("wam_one_pole")
    r = sc.robot
    ik = SwivelIK(r, [sc.start, sc.goal])
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(r.lower, r.upper)
        tip = r.tip_pose(q)
        assert np.allclose(tip.act(ik.w_in_tip), r.data.oMi[WRIST_JOINT].translation, atol=1e-12)


def test_solve_reaches_the_pose_and_swivel_and_only_the_elbow_turns():
    sc = load_scenario("wam_one_pole")
    r = sc.robot
    pose = sc.trajectory().reference(0)
    ik = SwivelIK(r, [sc.start, sc.goal])
    phi0 = ik.swivel(sc.q0, pose)
    q = sc.q0
    for dphi in np.linspace(0.05, 1.0, 20):  # continuation, as the oracle walks its grid
        q = ik.solve(pose, phi0 + dphi, q)
        assert q is not None
    e_p, e_o = error_norms("pose", pose, r.tip_pose(q))
    assert e_p < 1e-5 and e_o < 1e-5
    assert abs(ik.swivel(q, pose) - (phi0 + 1.0)) < 1e-6
    # the tip held, the elbow swung: by the chord of a 1 rad turn about the shoulder-wrist line
    pin.forwardKinematics(r.model, r.data, sc.q0)
    e0 = r.data.oMi[ELBOW_JOINT].translation.copy()
    pin.forwardKinematics(r.model, r.data, q)
    e1 = r.data.oMi[ELBOW_JOINT].translation.copy()
    u = pose.act(ik.w_in_tip) - ik.shoulder
    u /= np.linalg.norm(u)
    v0 = e0 - ik.shoulder
    radius = np.linalg.norm(v0 - (v0 @ u) * u)
    assert np.linalg.norm(e1 - e0) == pytest.approx(2 * radius * np.sin(0.5), rel=1e-5)


def test_trace_walks_a_self_motion_curve_through_the_wrist_singularity_in_small_joint_steps():
    from cts_ros.eval._oracle_swivel import SelfMotionCurves

    sc = load_scenario("wam_one_pole")
    r = sc.robot
    q = sc.q0.copy()
    q[5] = 0.01  # joint 6 near 0: the wrist nearly singular, joints 5 and 7 turn fast along the curve
    pose = r.tip_pose(q).copy()
    h = 0.04
    samples, stalled = SelfMotionCurves(r).trace(pose, q, h)
    Q = np.array(samples)
    assert not stalled and len(Q) > 20 and np.array_equal(Q[0], q)
    for s in Q:
        e_p, e_o = error_norms("pose", pose, r.tip_pose(s))
        assert e_p < 1e-6 and e_o < 1e-6
    # both ways from q: neighbours along each way at most 1.5 h apart in every joint
    gaps = np.abs(np.diff(Q, axis=0)).max(axis=1)
    back = int(np.argmax(gaps > 1.5 * h)) if np.any(gaps > 1.5 * h) else len(gaps)  # where the second way starts
    assert np.all(gaps[:back] <= 1.5 * h)
    assert np.abs(Q[back + 1] - q).max() <= 1.5 * h or back == len(gaps)
    # near the singularity joint 5 turns by over a radian while the swivel moves by under 3 degrees: a 2-degree
    # swivel grid has one or two samples there, this trace has dozens, none more than 1.5 h from the next
    ik = SwivelIK(r, [pose])
    phi = np.unwrap([ik.swivel(s, pose) for s in Q[:back + 1]])
    far = np.abs(Q[:back + 1, 4] - q[4]) > 1.0
    assert far.any() and np.degrees(np.abs(phi[far.argmax()] - phi[0])) < 3.0
