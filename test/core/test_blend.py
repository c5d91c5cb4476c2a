"""Smooth switching of self motion (self_motion_blend, core/blend.py): 'none' is the paper's motion exactly; 'smooth'
ramps the self-motion gain, its hysteresis suppresses chatter, and what a rollout checked is what is executed."""
import numpy as np
import pytest

from cts_ros.core.blend import blend_gain, gamma_off, ramp_level, ramp_out_end
from cts_ros.core.scenario import load_scenario
from cts_ros.core.strategy import CTSParams, run

SMOOTH = {"self_motion_blend": "smooth", "blend_window": 20}


@pytest.fixture(scope="module")
def planar():
    return load_scenario("planar_point")


def _run(sc, **over):
    pl = sc.planner("cts", **over)
    return pl, run(pl, sc.q0, sc.tolerance)


def _first_decision(pl, q0):
    """Execute as run() does up to the first decision; (t, state, decision)."""
    st = pl.evaluate(q0)
    for t in range(pl.traj.steps):
        out = pl.step(st, t)
        if out.kind == "decide":
            return t, st, pl.decide(st.q, t, st)
        st = pl.evaluate(out.q_next)
    raise AssertionError("no decision")


def test_ramp_levels_rise_and_fall_by_one_and_a_short_period_is_a_triangle():
    W, N = 5, 1000
    # the stop condition holds after step 12 of a period started at 10: level 3 there, so two more steps out
    end = ramp_out_end(12, 10, W, N)
    assert end == 14
    levels = [ramp_level(u, 10, W, N, end) for u in range(10, end + 1)]
    assert levels == [1, 2, 3, 2, 1]
    # a long one: up to W, held, then down from W; the (N - u) term winds it down before the task's end
    end = ramp_out_end(40, 10, W, N)
    g = [blend_gain(u, 10, W, N, end) for u in range(10, end + 1)]
    assert g[0] == g[-1] == 1 / W and max(g) == 1.0 and np.max(np.abs(np.diff([0, *g, 0]))) <= 1 / W + 1e-15
    assert [ramp_level(u, 990, W, N) for u in range(995, 1000)] == [5, 4, 3, 2, 1]
    assert ramp_out_end(7, 0, 1, N) == 7 and blend_gain(7, 0, 1, N, 7) == 1.0  # W = 1: no ramp


def test_the_gamma_h_stop_has_a_band_above_zero():
    # |grad H*| = 2, |q_dot_h| = 0.5: with c = 0.1 the self motion ends only at Gamma_h >= 0.1, the paper's at 0
    assert gamma_off(0.0, 2.0, 0.5, 0.0) and not gamma_off(-1e-9, 2.0, 0.5, 0.0)
    assert not gamma_off(0.05, 2.0, 0.5, 0.1) and gamma_off(0.1, 2.0, 0.5, 0.1)


def test_bad_blend_knobs_are_refused():
    for bad in ({"self_motion_blend": "soft"}, {"blend_window": 0}, {"blend_gamma_hysteresis": 1.0},
                {"blend_h_hysteresis": -0.1}, {"blend_lead": 1.5}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            CTSParams(**bad).validate()


def test_none_is_todays_motion_and_ignores_the_blend_knobs(planar):
    _, base = _run(planar)
    # today's run, as measured before the blend existed (cts_sim --json of planar_point; pinned)
    assert base.success and len(base.self_motion) == 37
    assert (base.self_motion[0]["start"], base.self_motion[0]["end"], base.self_motion[0]["behavior"]) == (31, 52, 2)
    assert base.min_clearance == pytest.approx(0.32599747500381676, abs=1e-12)
    _, other = _run(planar, blend_window=7, blend_h_hysteresis=0.3, blend_gamma_hysteresis=0.5, blend_lead=1.0)
    assert np.array_equal(other.q, base.q) and other.self_motion == base.self_motion
    # smooth without a ramp, hysteresis or lead executes bit for bit the same path: the blend is the only change
    _, flat = _run(planar, self_motion_blend="smooth", blend_window=1, blend_h_hysteresis=0.0,
                   blend_gamma_hysteresis=0.0, blend_lead=0.0)
    assert np.array_equal(flat.q, base.q) and [p["start"] for p in flat.self_motion] == \
        [p["start"] for p in base.self_motion]


def test_smooth_gain_ramps_without_a_step_larger_than_the_ramp_allows(planar):
    pl = planar.planner("cts", **SMOOTH)
    W = pl.p.blend_window
    t, st0, dec = _first_decision(pl, planar.q0)
    ro = dec.rollout
    assert not dec.no_solution and ro.tau > 2 * W
    gains = []
    for i, mo in enumerate(ro.motions):
        s = st0 if i == 0 else ro.states[i - 1]
        full = pl.motion(s, t + i, dec.choice.w1, self_motion=True, gain=1.0).dq_s  # the unblended self motion
        gains.append(float(mo.dq_s @ full / (full @ full)))
        assert np.allclose(mo.dq_s, gains[-1] * full, rtol=0, atol=1e-15)  # only scaled, never turned
    g = np.array(gains)
    assert g[0] == pytest.approx(1 / W) and g[-1] == pytest.approx(1 / W)  # 0 -> 1/W on, 1/W -> 0 off
    assert np.max(np.abs(np.diff(g))) <= 1 / W + 1e-12 and g.max() == pytest.approx(1.0)
    # the paper's switch would jump by the whole self motion: here by 1/W of it
    first_full = pl.motion(st0, t, dec.choice.w1, self_motion=True, gain=1.0).dq_s
    assert np.linalg.norm(ro.motions[0].dq_s) <= np.linalg.norm(first_full) / W + 1e-15


def test_executing_a_decision_step_by_step_gives_its_rollout_and_a_recheck_keeps_the_ramp(planar):
    pl = planar.planner("cts", **SMOOTH)
    t, st, dec = _first_decision(pl, planar.q0)
    ro, w1 = dec.rollout, dec.choice.w1
    span = (t, t + ro.tau - 1)
    # what the controller's loop does: Planner.step with the period's span, one step at a time
    q = st.q
    for i in range(ro.tau):
        out = pl.step(pl.evaluate(q), t + i, w1, span)
        assert out.kind == "move"
        q = out.q_next
        assert np.array_equal(q, ro.q[i])
    assert pl.step(pl.evaluate(q), span[1] + 1).kind in ("move", "decide")  # the period is over
    # a recheck from inside the period (still ramping in, before its stop) with start= continues the same ramp:
    # the same remaining steps, so the loop's period keeps its span
    u = t + 5
    again = pl.rollout(ro.q[4], u, w1, pl.evaluate(ro.q[4]), start=t)
    assert ro.reason in ("gamma_h>=0", "hstar>=h_th") and again.reason == ro.reason
    assert again.tau == ro.tau - 5 and all(np.array_equal(a, b) for a, b in zip(again.q, ro.q[5:]))
    with pytest.raises(ValueError, match="span"):
        pl.step(st, t, w1)  # smooth never guesses a gain


def test_hysteresis_suppresses_the_on_off_on_chatter(planar):
    # planar_point as printed switches its self motion on and off 37 times, most periods 1-3 steps long with
    # gaps of 1-4 steps. Without a ramp (W = 1) the hysteresis alone must remove most of that chatter.
    _, none = _run(planar)
    short = [p for p in none.self_motion if p["end"] - p["start"] < 3]
    assert len(short) >= 25
    _, guarded = _run(planar, self_motion_blend="smooth", blend_window=1, blend_lead=0.0)
    assert guarded.success
    assert len(guarded.self_motion) <= len(none.self_motion) // 3
    assert sum(p["end"] - p["start"] < 3 for p in guarded.self_motion) <= 2
