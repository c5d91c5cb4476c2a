"""Section IV equations, one test per property (cts-paper.md eqs. 10-16)."""
import numpy as np
import pytest

from cts_ros.core import cts
from cts_ros.core.model import load_robot

RNG = np.random.default_rng(7)


@pytest.fixture(scope="module")
def wam():
    return load_robot("wam7")


def random_J(wam, task="pose"):
    q = RNG.uniform(wam.lower * 0.8, wam.upper * 0.8)
    return wam.task_jacobian(q)


def test_generalized_inverses_satisfy_jgj(wam):
    J = random_J(wam)
    for w in (None, np.array([3.0, 1, 1, 1, 1, 1, 1]), np.array([0.2, 1, 1, 1, 1, 1, 1])):
        G = cts.weighted_pinv(J, w)
        assert np.allclose(J @ G, np.eye(6), atol=1e-9)  # J G = I (full row rank)
        assert np.allclose(J @ G @ J, J, atol=1e-9)


def test_self_motion_is_in_the_null_space(wam):
    J = random_J(wam)
    g = RNG.normal(size=7)
    for w1 in (0.1, 1.0, 7.0):
        qs = cts.self_motion_matrix(J, 0.01, cts.weights_vector(7, w1)) @ g
        assert np.linalg.norm(J @ qs) < 1e-12 * max(1.0, np.linalg.norm(g))


def test_y_symmetric_rank_n_minus_m_for_identity_weights(wam):
    J = random_J(wam)
    Y = cts.self_motion_matrix(J, 0.02)
    assert np.allclose(Y, Y.T, atol=1e-12)
    assert np.linalg.matrix_rank(Y, tol=1e-9) == 7 - 6


def test_weighted_y_is_n2_symmetric_not_symmetric(wam):
    # With eq. (10) as printed, N2 Y is symmetric, Y itself only for N2 = I (documented in cts.py).
    J = random_J(wam)
    w = cts.weights_vector(7, 5.0)
    Y = cts.self_motion_matrix(J, 1.0, w)
    assert np.allclose(np.diag(w) @ Y, (np.diag(w) @ Y).T, atol=1e-10)
    assert not np.allclose(Y, Y.T, atol=1e-6)


def test_sigma_from_eq13(wam):
    J = random_J(wam)
    Y = cts.self_motion_matrix(J, 1.0)
    s = cts.sigma(J)
    assert s[0] == pytest.approx(1.0)
    for i in range(7):  # A_i = sigma_i A_1 with N2 = I
        assert np.allclose(Y[:, i], s[i] * Y[:, 0], atol=1e-10)
    # and with weights: w1 A_i = w_i sigma_i A_1
    w1 = 3.3
    Yw = cts.self_motion_matrix(J, 1.0, cts.weights_vector(7, w1))
    for i in range(1, 7):
        assert np.allclose(w1 * Yw[:, i], 1.0 * s[i] * Yw[:, 0], atol=1e-9)


def test_w1_prime_cancels_row_one(wam):
    J = random_J(wam)
    g = RNG.normal(size=7)
    wp = cts.w1_prime(J, g)
    Y = cts.self_motion_matrix(J, 0.01, cts.weights_vector(7, wp))
    assert abs((Y @ g)[0]) < 1e-12
    # and not at another weight
    Y2 = cts.self_motion_matrix(J, 0.01, cts.weights_vector(7, wp * 2 + 1))
    assert abs((Y2 @ g)[0]) > 1e-8


@pytest.mark.parametrize("sign", [1, -1])
def test_sign_rule_gives_requested_gamma_s(wam, sign):
    hits = 0
    for _ in range(200):
        J = random_J(wam)
        g, gs = RNG.normal(size=7), RNG.normal(size=7)
        ch = cts.choose_w1(J, g, gs, 0.01, sign)
        if not ch.ok:
            assert np.isnan(ch.w1)
            continue
        hits += 1
        assert ch.w1 > 0
        recomputed = gs @ (cts.self_motion_matrix(J, 0.01, cts.weights_vector(7, ch.w1)) @ g)
        assert np.sign(recomputed) == sign  # the sign we claim is the sign we get
        assert recomputed == pytest.approx(ch.gamma_s, rel=1e-4)  # closed form vs. matrix, random (ill-conditioned) J
    assert hits > 100


def test_fig2_rule_alone_can_be_wrong_so_we_do_not_use_it(wam):
    # cts-paper.md note 2: with w1' > 1, Fig. 2 says w1 < w1' gives Gamma_s > 0. Find a case where it does not.
    found = False
    for _ in range(500):
        J = random_J(wam)
        g, gs = RNG.normal(size=7), RNG.normal(size=7)
        wp = cts.w1_prime(J, g)
        if wp > 1:
            if cts.gamma_s_of(J, g, gs, 0.01, wp / 2) < 0:
                found = True
                ch = cts.choose_w1(J, g, gs, 0.01, +1, prefer_identity=False)
                assert ch.ok and ch.gamma_s > 0
                break
    assert found


def test_redundancy_greater_than_one_position_task():
    robot = load_robot("wam7", task="position")  # m = 3, r = 4
    ok = 0
    for _ in range(50):
        q = RNG.uniform(robot.lower * 0.8, robot.upper * 0.8)
        J = robot.task_jacobian(q)
        assert J.shape == (3, 7)
        g, gs = RNG.normal(size=7), RNG.normal(size=7)
        for sign in (1, -1):
            ch = cts.choose_w1(J, g, gs, 0.01, sign)
            if ch.ok:
                ok += 1
                qs = cts.self_motion_matrix(J, 0.01, cts.weights_vector(7, ch.w1)) @ g
                assert np.linalg.norm(J @ qs) < 1e-12
                assert np.sign(gs @ qs) == sign
    assert ok > 50


def test_closed_form_self_motion_equals_matrix_form(wam):
    for _ in range(20):
        J = random_J(wam)
        g = RNG.normal(size=7)
        z = cts.null_vector(J)
        assert np.linalg.norm(J @ z) < 1e-10 and abs(np.linalg.norm(z) - 1) < 1e-12
        for w in (None, cts.weights_vector(7, 0.3), cts.weights_vector(7, 5.0)):
            assert np.allclose(cts.self_motion(J, 0.01, g, w), cts.self_motion_matrix(J, 0.01, w) @ g,
                               atol=1e-9 * np.linalg.norm(g))
        assert np.allclose(cts.task_motion(J, np.ones(6)), cts.weighted_pinv(J) @ np.ones(6))


def test_task_and_null_from_one_factorization(wam):
    for _ in range(20):
        J = random_J(wam)
        x = RNG.normal(size=6)
        dq_h, z = cts.task_and_null(J, x)
        assert np.allclose(dq_h, cts.weighted_pinv(J) @ x)
        assert np.allclose(z, cts.null_vector(J), atol=1e-8)


def test_unreachable_sign_says_why_and_is_no_collision():
    # J = [1 1] (m = 1, n = 2): z = (1, -1)/sqrt(2); grad H = (1, -1) gives w1' = -1 <= 0, so for every w1 > 0
    # Gamma_s has one sign (here > 0): behaviour (2) (sign -1) has no weight, and choose_w1 says so
    J = np.array([[1.0, 1.0]])
    g, gs = np.array([1.0, -1.0]), np.array([1.0, 0.0])
    ok = cts.choose_w1(J, g, gs, 0.01, +1)
    assert ok.ok and ok.gamma_s > 0 and ok.reason == ""
    ch = cts.choose_w1(J, g, gs, 0.01, -1)
    assert not ch.ok and np.isnan(ch.w1) and ch.w1_prime == pytest.approx(-1.0)
    assert ch.reason.startswith("no weight gives the requested sign")
    for w1 in (1e-6, 0.1, 1.0, 10.0, 1e6):  # the claim: no positive weight does
        assert cts.gamma_s_of(J, g, gs, 0.01, w1) > 0
    # w_joint without influence on Gamma_s (z_joint g_joint = 0, w1' undefined): Gamma_s is the same for every
    # w1 (here < 0), so sign -1 is reached by w1 = 1 and sign +1 by no weight
    g0 = np.array([0.0, 1.0])
    assert cts.gamma_s_of(J, g0, gs, 0.01, 1.0) < 0
    neg = cts.choose_w1(J, g0, gs, 0.01, -1, prefer_identity=False)
    assert neg.ok and neg.w1 == 1.0 and neg.gamma_s < 0 and np.isnan(neg.w1_prime)
    pos = cts.choose_w1(J, g0, gs, 0.01, +1)
    assert not pos.ok and "no weight gives the requested sign" in pos.reason
    # WeightChoice keeps its 4-argument construction (control.py builds one)
    assert cts.WeightChoice(1.0, 2.0, 0.5, True).reason == ""
