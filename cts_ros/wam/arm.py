"""Barrett WAM 7-DOF (wrist) data and unit conversions. Pure numpy, no I/O.

§ numbers refer to the Barrett WAM CAN fact sheet (barrett-wam-can.md, see README); "LB" is
BarrettTechnology/libbarrett, "BTC" is btclient, "OWD" is personalrobotics/owd, "MAN" is Barrett's WAM
manual, as in that sheet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

DOF = 7
JOINT_NAMES = tuple(f"wam_j{i}" for i in range(1, DOF + 1))

# §8.3 gear ratio of the wrist differential (motors 5/6). LB wam7w.conf j2mp uses 9.7; MAN Table 8 and
# BTC WAM7.conf use 9.48 (older wrist). Selectable because it depends on the wrist revision.
N56_LIBBARRETT = 9.7
N56_MANUAL = 9.48


def j2mp(n56: float = N56_LIBBARRETT) -> np.ndarray:
    """Joint-to-motor position matrix, motor angle = j2mp @ q (§8.3, LB config/wam7w.conf ``j2mp``).

    Args:
        n56: the wrist differential's ratio (N56_LIBBARRETT or N56_MANUAL, by wrist revision).

    Returns:
        The 7×7 matrix.
    """
    m = np.zeros((DOF, DOF))
    m[0, 0] = -42.0
    m[1, 1], m[1, 2] = 28.25, -16.8155      # shoulder differential: N2 = 28.25, n3 = 1.68
    m[2, 1], m[2, 2] = -28.25, -16.8155
    m[3, 3] = -18.0
    m[4, 4], m[4, 5] = n56, -n56            # wrist differential
    m[5, 4], m[5, 5] = n56, n56
    m[6, 6] = -14.93
    return m


def m2jp(n56: float = N56_LIBBARRETT) -> np.ndarray:
    """Motor-to-joint position matrix, m2jp = j2mp^-1 (§8.3, derived).

    Args:
        n56: the wrist differential's ratio.

    Returns:
        The 7×7 matrix.
    """
    return np.linalg.inv(j2mp(n56))


J2MP = j2mp()
M2JP = m2jp()

# §8.2 mechanical joint stops (MAN Table 6; LB config/autotension.conf jp_stop_high/low)
JOINT_UPPER = np.array([2.6, 2.0, 2.8, 3.1, 1.24, 1.6, 3.0])
JOINT_LOWER = np.array([-2.6, -2.0, -2.8, -0.9, -4.76, -1.6, -3.0])
# §8.2 home pose (LB config/calibration_data/wam7w/zerocal.conf)
HOME = np.array([0.0, -2.0, 0.0, 3.13, 0.0, 0.0, 0.0])

# §8.5 libbarrett default joint-position PID (LB config/wam7w.conf joint_position_control), joint N·m
KP = np.array([900.0, 2500.0, 600.0, 500.0, 50.0, 50.0, 8.0])
KI = np.array([2.5, 5.0, 2.0, 0.5, 0.5, 0.5, 0.1])
KD = np.array([10.0, 20.0, 5.0, 2.0, 0.5, 0.5, 0.05])
CONTROL_SIGNAL_LIMIT = np.array([25.0, 20.0, 15.0, 15.0, 5.0, 5.0, 5.0])
# §4 / §8.5 joint velocity low-pass, rad/s, the same on every joint (LB wam7w.conf joint_velocity_filter omega_p)
VELOCITY_FILTER_OMEGA = 180.0
# §8.4 libbarrett default loop rate
DEFAULT_RATE_HZ = 500.0

# §3.2 MT (puck-side torque clamp, puck units) that btclient/OWD write: J1-3 4860, J4 4320, J5-6 3900,
# J7 one of 1370/1600/3200 depending on the file (BTC btsystem.c, btutil/main.h, btdiag.c; OWD Puck.cc).
# 1600 is taken here for J7 (⚠ middle value; read MT from the arm).
MT = np.array([4860, 4860, 4860, 4320, 3900, 3900, 1600], dtype=int)

# §2.3 CTS: btutil's default for the WAM role (BTC src/btutil/main.h); OWD assumes it too.
DEFAULT_CTS = 4096
# §5 typical IPNM: OWD's hard-coded values (OWD owd/openwam/WAM.cc); libbarrett's constant 2700 (LB puck.h
# DEFAULT_IPNM) is used only for safety limits. ⚠ Always read IPNM from the pucks.
TYPICAL_IPNM = np.array([2472, 2472, 2472, 2472, 6105, 6105, 21400], dtype=int)
DEFAULT_IPNM = 2700

# §4 joint-encoder counts per revolution (LB wam7w.conf joint_encoder_counts); 0 = none fitted
JOINT_ENCODER_COUNTS = (1578399, 655360, 655360, 327680, 0, 0, 0)

# §7.1 safety-module defaults (WIKI-SAFE): VL in Q4.12 m/s, TL in puck units
VL1_DEFAULT, VL2_DEFAULT = 2048, 4096
TL1_DEFAULT, TL2_DEFAULT = 4731, 5204
VL_SCALE = 4096.0  # Q4.12: value = m/s * 4096

TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------- conversions

def counts_to_motor_angle(counts, cts=DEFAULT_CTS) -> np.ndarray:
    """Motor angle [rad] = counts · 2π / CTS (§4, LB motor_puck.cpp).

    Args:
        counts: encoder counts (any shape).
        cts: counts per motor revolution, scalar or per puck.

    Returns:
        The motor angles [rad].
    """
    return np.asarray(counts, dtype=float) * TWO_PI / np.asarray(cts, dtype=float)


def motor_angle_to_counts(angle, cts=DEFAULT_CTS) -> np.ndarray:
    """Nearest whole count for a motor angle (inverse of :func:`counts_to_motor_angle`).

    Args:
        angle: motor angles [rad].
        cts: counts per motor revolution, scalar or per puck.

    Returns:
        The counts, int64.
    """
    return np.rint(np.asarray(angle, dtype=float) * np.asarray(cts, dtype=float) / TWO_PI).astype(np.int64)


def joint_to_motor(q: Sequence[float], j2mp_: np.ndarray = J2MP) -> np.ndarray:
    """motor angle = j2mp · q (§8.3).

    Args:
        q: the 7 joint positions [rad].
        j2mp_: the joint-to-motor matrix.

    Returns:
        The 7 motor angles [rad].
    """
    return j2mp_ @ np.asarray(q, dtype=float)


def joint_torque_to_motor(tau: Sequence[float], m2jp_: np.ndarray = M2JP) -> np.ndarray:
    """Motor torque = j2mt · τ with j2mt = m2jpᵀ (§5, LB low_level_wam-inl.h).

    Args:
        tau: the 7 joint torques [N·m].
        m2jp_: the motor-to-joint matrix.

    Returns:
        The 7 motor torques [N·m].
    """
    return m2jp_.T @ np.asarray(tau, dtype=float)


def motor_torque_to_joint(tau_m: Sequence[float], j2mp_: np.ndarray = J2MP) -> np.ndarray:
    """Joint torque from motor torques: τ = j2mpᵀ · τ_m (power balance; inverse of the above).

    Args:
        tau_m: the 7 motor torques [N·m].
        j2mp_: the joint-to-motor matrix.

    Returns:
        The 7 joint torques [N·m].
    """
    return j2mp_.T @ np.asarray(tau_m, dtype=float)


def motor_torque_to_puck(tau_m: Sequence[float], ipnm, limit=None) -> np.ndarray:
    """Puck units = motor N·m × IPNM (§5), clamped to ±limit (default ±8191) and floored as libbarrett does.

    Args:
        tau_m: motor torques [N·m].
        ipnm: puck units per N·m, scalar or per puck.
        limit: a scalar or one value per puck (e.g. min(MT, TL2)); it is itself capped at 8191.

    Returns:
        The puck torques, int64.

    Raises:
        ValueError: a non-finite torque: it must never reach the bus.
    """
    t = np.asarray(tau_m, dtype=float) * np.asarray(ipnm, dtype=float)
    if not np.all(np.isfinite(t)):
        raise ValueError(f"non-finite motor torque {tau_m}")
    lim = np.minimum(8191.0, np.full(t.shape, 8191.0) if limit is None else np.asarray(limit, dtype=float))
    return np.floor(np.clip(t, -lim, lim)).astype(np.int64)


def puck_to_motor_torque(units, ipnm) -> np.ndarray:
    """Motor N·m = puck units / IPNM (§5).

    Args:
        units: puck torques.
        ipnm: puck units per N·m, scalar or per puck.

    Returns:
        The motor torques [N·m].
    """
    return np.asarray(units, dtype=float) / np.asarray(ipnm, dtype=float)


def velocity_limit_to_q412(mps: float) -> int:
    """VL1/VL2 of the safety module are Q4.12 m/s (§7.1).

    Args:
        mps: a speed [m/s].

    Returns:
        The property value.
    """
    return int(round(mps * VL_SCALE))


@dataclass
class Transmission:
    """Per-arm conversion chain counts ↔ motor ↔ joint and N·m → puck units, with the values read from the pucks."""

    cts: np.ndarray = field(default_factory=lambda: np.full(DOF, DEFAULT_CTS, dtype=float))
    ipnm: np.ndarray = field(default_factory=lambda: TYPICAL_IPNM.astype(float))
    n56: float = N56_LIBBARRETT
    puck_limit: Optional[np.ndarray] = None  # per-puck |units| cap, e.g. min(MT, TL2-1)

    def __post_init__(self) -> None:
        self.cts = np.asarray(self.cts, dtype=float)
        self.ipnm = np.asarray(self.ipnm, dtype=float)
        self.j2mp = j2mp(self.n56)
        self.m2jp = np.linalg.inv(self.j2mp)
        # LB low_level_wam-inl.h: j2pp = diag(CTS/2π)·j2mp, p2jp = m2jp·diag(2π/CTS), j2pt = diag(IPNM)·m2jpᵀ
        self.p2jp = self.m2jp @ np.diag(TWO_PI / self.cts)
        self.j2pp = np.diag(self.cts / TWO_PI) @ self.j2mp
        self.j2pt = np.diag(self.ipnm) @ self.m2jp.T
        self._lim = np.minimum(8191.0, np.full(DOF, 8191.0) if self.puck_limit is None
                               else np.asarray(self.puck_limit, dtype=float))
        # the same matrices as rows of (column, coefficient) without the zeros, and the limits as floats, for
        # the list-in/list-out variants below: the control loop's 7-element work in plain Python floats
        self._p2jp_rows = _sparse_rows(self.p2jp)
        self._j2pt_rows = _sparse_rows(self.j2pt)
        self._j2mpT_rows = _sparse_rows(self.j2mp.T)
        self._lim_list = self._lim.tolist()
        self._ipnm_list = self.ipnm.tolist()

    def counts_to_joint(self, counts: Sequence[int]) -> np.ndarray:
        """Returns the 7 joint positions [rad] for the 7 pucks' encoder counts (p2jp · counts, §4)."""
        return self.p2jp @ np.asarray(counts, dtype=float)

    def joint_to_counts(self, q: Sequence[float]) -> np.ndarray:
        """Returns the 7 pucks' nearest encoder counts (int64) for joint positions ``q`` [rad] (j2pp · q)."""
        return np.rint(self.j2pp @ np.asarray(q, dtype=float)).astype(np.int64)

    def joint_torque_to_puck(self, tau: Sequence[float]) -> np.ndarray:
        """j2pt · τ, clamped to ±min(puck_limit, 8191) and floored (§5).

        Args:
            tau: the 7 joint torques [N·m].

        Returns:
            The 7 puck torques, int64.

        Raises:
            ValueError: a non-finite torque.
        """
        t = self.j2pt @ np.asarray(tau, dtype=float)
        if not np.isfinite(t).all():
            raise ValueError(f"non-finite joint torque {tau}")
        lim = self._lim
        return np.floor(np.minimum(np.maximum(t, -lim), lim)).astype(np.int64)

    def puck_to_joint_torque(self, units: Sequence[int]) -> np.ndarray:
        """Returns the 7 joint torques [N·m] that the 7 puck torques ``units`` apply."""
        return motor_torque_to_joint(puck_to_motor_torque(units, self.ipnm), self.j2mp)

    # List-in/list-out variants of the three conversions of every control cycle. Same arithmetic in Python
    # floats (the matrices are sparse: at most two terms per row); the sums are rounded term by term, so a
    # result can differ from the numpy product above in the last bit (BLAS may fuse multiply-adds).

    def counts_to_joint_list(self, counts: Sequence[int]) -> list:
        """Returns :meth:`counts_to_joint` of a list of 7 counts, as a list of floats."""
        out = []
        for row in self._p2jp_rows:
            s = 0.0
            for j, c in row:
                s += c * counts[j]
            out.append(s)
        return out

    def joint_torque_to_puck_list(self, tau: Sequence[float]) -> list:
        """:meth:`joint_torque_to_puck` on a list of 7 joint torques (the same clamp and floor).

        Args:
            tau: the 7 joint torques [N·m].

        Returns:
            The 7 puck torques, a list of ints.

        Raises:
            ValueError: a non-finite torque.
        """
        out = []
        for row, lim in zip(self._j2pt_rows, self._lim_list):
            t = 0.0
            for j, c in row:
                t += c * tau[j]
            if not math.isfinite(t):
                raise ValueError(f"non-finite joint torque {np.asarray(tau, dtype=float)}")
            t = -lim if t < -lim else t      # = np.minimum(np.maximum(t, -lim), lim), as above
            out.append(math.floor(lim if t > lim else t))
        return out

    def puck_to_joint_torque_list(self, units: Sequence[int]) -> list:
        """Returns :meth:`puck_to_joint_torque` of a list of 7 puck torques, as a list of floats."""
        tm = [u / ip for u, ip in zip(units, self._ipnm_list)]
        out = []
        for row in self._j2mpT_rows:
            s = 0.0
            for j, c in row:
                s += c * tm[j]
            out.append(s)
        return out


def _sparse_rows(m: np.ndarray) -> tuple:
    return tuple(tuple((j, float(c)) for j, c in enumerate(row) if c != 0.0) for row in np.asarray(m, dtype=float))
