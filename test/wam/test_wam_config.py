"""DriverConfig's validation: every value the loop cannot run safely with is refused, naming the parameter."""

import pytest

from cts_ros.wam import arm
from cts_ros.wam.config import DriverConfig

# --------------------------------------------------------------------------- configuration

# scalars that must be finite and > 0 (NaN compares false: a NaN timeout, step or factor would switch the
# watchdog, the jump check or the over-velocity fault off without a word)
_POSITIVE = ("command_timeout", "max_joint_step", "velocity_fault_factor", "n56",
             "velocity_filter_omega", "reply_timeout")
# reply_deadline 0: from the protocol's timing (cts_ros.wam.timing); reply_margin 0: no host allowance
_NON_NEGATIVE = ("wake_wait", "wake_spacing", "safety_spacing", "reply_deadline", "reply_margin")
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
