"""Section III: distances against hand-computed cases, analytic against finite-difference gradients, swept
collision."""
import numpy as np
import pytest

from cts_ros.core.distance import DistanceField, Obstacle, weights
from cts_ros.core.model import load_robot
from cts_ros.core.scenario import load_scenario

PLANAR_R = 0.01  # link radius in urdf/planar4.urdf


@pytest.fixture(scope="module")
def planar():
    return load_robot("planar4")


@pytest.fixture(scope="module")
def wam():
    return load_robot("wam7")


def test_point_distance_planar_hand_computed(planar):
    # q = 0: all links on the x axis, link i spans x in [2(i-1), 2i]. A point at (3, 1) is 1 above link 2.
    f = DistanceField(planar, [Obstacle("point", [3.0, 1.0, 0.0])], delta=0.5)
    st = f.evaluate(np.zeros(4))
    expected = [np.hypot(1, 1), 1.0, np.hypot(1, 1), np.hypot(3, 1)]  # link 1 ends at (2,0), link 3 starts at (4,0)
    assert np.allclose(st.d, np.array(expected) - PLANAR_R, atol=1e-6)
    assert st.nearest_link == 1 and st.hstar == pytest.approx(1.0 - PLANAR_R, abs=1e-6)


def test_h_is_weighted_sum(planar):
    f = DistanceField(planar, [Obstacle("point", [3.0, 1.0, 0.0])], delta=0.3)
    st = f.evaluate(np.array([0.1, 0.4, -0.3, 0.9]))
    beta = 0.3 ** (st.d - st.d.min())
    assert st.h == pytest.approx(float(beta @ st.d))
    assert np.allclose(weights(st.d, 0.3), beta)
    assert beta[st.nearest_link] == pytest.approx(1.0)


def test_shapes_hand_computed(wam):
    q = np.zeros(7)  # arm straight up along z from the shoulder at (0, 0, 0.346)
    # upper arm capsule: radius 0.05 around the z axis, z in [0.446, 0.896]
    cases = [
        (Obstacle("sphere", [0.3, 0.0, 0.55], radius=0.05), 0.3 - 0.05 - 0.05),
        (Obstacle("cylinder", [0.0, 0.4, 0.55], radius=0.02, length=0.1), 0.4 - 0.02 - 0.05),
        (Obstacle("box", [-0.35, 0.0, 0.55], size=(0.1, 0.1, 0.1)), 0.35 - 0.05 - 0.05),
    ]
    for obs, expect in cases:
        f = DistanceField(wam, [obs], delta=0.5)
        st = f.evaluate(q)
        assert st.d[2] == pytest.approx(expect, abs=1e-6), obs.shape


@pytest.mark.parametrize("beta_gradient", ["full", "frozen"])
def test_analytic_gradient_matches_finite_difference(wam, beta_gradient):
    # a tilted pole: a vertical one is parallel to the J1 column and then the nearest pair is not unique
    obstacles = [Obstacle.from_dict({"shape": "cylinder", "radius": 0.01, "length": 0.7, "bottom": [0.35, 0, 0],
                                     "rpy": [0.3, 0.2, 0.0]}),
                 Obstacle("sphere", [0.2, -0.3, 0.5], radius=0.05)]
    f = DistanceField(wam, obstacles, delta=0.01, beta_gradient=beta_gradient)
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(30):
        q = rng.uniform(wam.lower * 0.7, wam.upper * 0.7)
        st = f.evaluate(q, "analytic")
        if not np.all(np.isfinite(st.d)) or st.hstar < 0.02:
            continue
        # central differences as the reference (eq. 6's forward difference is tested below); the step is large
        # enough that coal's GJK tolerance (~1e-8 m) does not dominate the difference quotient
        h = 1e-4
        num_h, num_s = np.zeros(7), np.zeros(7)
        for j in range(7):
            e = np.zeros(7)
            e[j] = h
            sp, sm = f.evaluate(q + e, "none"), f.evaluate(q - e, "none")
            if sp.nearest_link != st.nearest_link or sm.nearest_link != st.nearest_link:
                break  # nearest pair not unique here
            num_h[j] = (sp.h - sm.h) / (2 * h)
            num_s[j] = (sp.hstar - sm.hstar) / (2 * h)
        else:
            assert np.allclose(st.grad_hstar, num_s, atol=2e-3, rtol=1e-2)
            if beta_gradient == "full":
                assert np.allclose(st.grad_h, num_h, atol=5e-3, rtol=1e-2)
            checked += 1
    assert checked >= 10


def test_eq6_forward_difference_close_to_analytic(planar):
    f = DistanceField(planar, [Obstacle("point", [3.0, 1.0, 0.0])], delta=0.1)
    q = np.array([0.2, 1.2, 1.3, 1.4])
    a = f.evaluate(q, "analytic")
    d = f.evaluate(q, "fd", fd_step=1e-7)
    assert np.allclose(a.grad_hstar, d.grad_hstar, atol=1e-5)
    assert np.allclose(a.grad_h, d.grad_h, atol=1e-4)
    assert np.allclose(a.J, d.J)  # the Jacobian still belongs to q after the extra evaluations


def test_swept_check_catches_pass_through_point(planar):
    # Link 1 sweeps across a point obstacle between two samples that are both clear.
    f = DistanceField(planar, [Obstacle("point", [1.0, 0.0, 0.0])], delta=0.5)
    q0 = np.array([-0.3, 0, 0, 0])
    q1 = np.array([0.3, 0, 0, 0])
    assert f.hstar(q0) > 0.2 and f.hstar(q1) > 0.2  # both end points are clear
    hit, s, _ = f.swept_collision(q0, q1)
    assert hit and 0.3 < s < 0.7
    # and a motion that stays clear is certified clear
    hit, _, _ = f.swept_collision(np.array([0.3, 0, 0, 0]), np.array([0.6, 0, 0, 0]))
    assert not hit


def test_margin_counts_as_collision(planar):
    f = DistanceField(planar, [Obstacle("point", [3.0, 0.05, 0.0])], delta=0.5, margin=0.1)
    hit, s, c = f.swept_collision(np.zeros(4), np.zeros(4) + 1e-6)
    assert hit and s == 0.0


def test_bad_obstacles_are_rejected():
    with pytest.raises(ValueError, match="shape"):
        Obstacle("cone", [0, 0, 0])
    with pytest.raises(ValueError, match="finite"):
        Obstacle("point", [np.nan, 0, 0])
    with pytest.raises(ValueError, match="radius"):
        Obstacle("sphere", [0, 0, 0], radius=-1)
    with pytest.raises(ValueError):
        Obstacle.from_dict({"shape": "box", "position": [0, 0, 0], "size": [1, 1]})


def test_distances_are_a_function_of_q_alone():
    """The same q gives the same distances, gradients and nearest points bit for bit, whatever was queried
    before (coal's GJK warm start would make them depend on the previous query, by up to its tolerance, and
    the decision worker's predicted path would drift from the loop's)."""
    sc = load_scenario("wam_two_poles")
    field_ = sc.planner("cts").field
    rng = np.random.default_rng(3)
    qs = [sc.q0 + rng.normal(0.0, 0.3, 7) for _ in range(30)]
    first = [field_.evaluate(q) for q in qs]
    for q, a in zip(reversed(qs), reversed(first)):
        b = field_.evaluate(q)
        assert np.array_equal(a.d, b.d) and np.array_equal(a.grad_h, b.grad_h)
        assert np.array_equal(a.p_link, b.p_link) and np.array_equal(a.p_obs, b.p_obs)
        assert field_.hstar(q) == b.hstar


def test_tightened_step_limit_bounds_every_step():
    """A caller's tighter step limit (the controller keeps planned steps inside its own max step) is what the
    planner's uniform velocity scaling uses."""
    sc = load_scenario("wam_two_poles")
    pl = sc.planner("cts")
    pl.step_limit = np.minimum(pl.step_limit, 1e-4)
    st = pl.evaluate(sc.q0)
    mo = pl.motion(st, 0, None, self_motion=True)
    assert mo.limited and np.max(np.abs(mo.dq)) <= 1e-4 * (1 + 1e-12)


def _wam_urdf_without(tmp_path, collisions: list[str]) -> str:
    """The bundled wam7 URDF with the named <collision> elements removed."""
    import re

    from cts_ros.core.model import share_dir

    text = (share_dir() / "urdf" / "wam7.urdf").read_text()
    for name in collisions:
        text, n = re.subn(rf'\s*<collision name="{name}">.*?</collision>', "", text)
        assert n == 1, name
    path = tmp_path / "wam7_partial.urdf"
    path.write_text(text)
    return str(path)


def test_link_without_collision_geometry_takes_no_part_in_h(tmp_path, wam):
    # wam_link5 carries one collision (wrist_base); without it that link has no distance (+inf) and beta = 0:
    # H, its gradients and eq. (6) must stay finite and equal the sum over the other links
    robot = load_robot(_wam_urdf_without(tmp_path, ["wrist_base"]), tip_frame="wam_tool", base_frame="wam_base")
    obstacles = [Obstacle.from_dict({"shape": "cylinder", "radius": 0.01, "length": 0.7, "bottom": [0.35, 0, 0],
                                     "rpy": [0.3, 0.2, 0.0]})]
    f = DistanceField(robot, obstacles, delta=0.01)
    full = DistanceField(wam, obstacles, delta=0.01)
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(20):
        q = rng.uniform(wam.lower * 0.7, wam.upper * 0.7)
        st, ref = f.evaluate(q, "analytic"), full.evaluate(q, "none")
        assert st.d[4] == np.inf
        others = np.arange(7) != 4
        assert np.allclose(st.d[others], ref.d[others], atol=1e-9)
        fin = st.d[others]
        assert st.hstar == pytest.approx(fin.min())
        assert st.h == pytest.approx(float((0.01 ** (fin - fin.min())) @ fin))
        assert np.all(np.isfinite(st.grad_h)) and np.all(np.isfinite(st.grad_hstar))
        fd = f.evaluate(q, "fd", fd_step=1e-7)
        assert np.all(np.isfinite(fd.grad_h)) and np.all(np.isfinite(fd.grad_hstar))
        if st.hstar < 0.02:
            continue
        e = 1e-4 * np.eye(7)
        sp = [f.evaluate(q + e[j], "none") for j in range(7)]
        sm = [f.evaluate(q - e[j], "none") for j in range(7)]
        if any(s.nearest_link != st.nearest_link for s in sp + sm):
            continue  # nearest pair not unique here
        num_h = np.array([(a.h - b.h) / 2e-4 for a, b in zip(sp, sm)])
        assert np.allclose(st.grad_h, num_h, atol=5e-3, rtol=1e-2)
        checked += 1
    assert checked >= 5


def test_robot_without_any_collision_geometry_sees_no_obstacle(tmp_path):
    names = ["shoulder_column", "shoulder", "upper_arm", "elbow", "elbow_offset", "forearm", "wrist_base",
             "wrist_pitch", "tool_plate"]
    robot = load_robot(_wam_urdf_without(tmp_path, names), tip_frame="wam_tool", base_frame="wam_base")
    f = DistanceField(robot, [Obstacle("sphere", [0.3, 0.0, 0.5], radius=0.05)], delta=0.5)
    for gradient in ("analytic", "fd"):
        st = f.evaluate(np.full(7, 0.2), gradient)
        assert st.hstar == np.inf and st.h == np.inf
        assert np.array_equal(st.grad_h, np.zeros(7)) and np.array_equal(st.grad_hstar, np.zeros(7))
