"""The simulated WAM's arm: rigid-body dynamics driven by the pucks' motor torques. No ROS.

:class:`ArmDynamics` is the part of :class:`~cts_ros.wam.sim.wam.SimWam` that integrates the arm (semi-implicit
Euler at ``sim_dt``, pinocchio's ABA) under the pucks' torques, friction, the idle brake and the mechanical
stops, and turns joint angles into encoder counts.

§ numbers refer to the WAM CAN fact sheet (barrett-wam-can.md).
"""
from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Optional, Sequence

import numpy as np

from .. import arm
from ..properties import STAT_READY
from ..protocol import MODE_TORQUE

_array = np.array
_JOINTS = range(arm.DOF)

if TYPE_CHECKING:
    from .devices import SimPuck


@dataclass
class SimParams:
    """Arm dynamics and puck behaviour knobs."""

    sim_dt: float = 0.0005
    q0: Sequence[float] = tuple(arm.HOME)
    viscous: Sequence[float] = (1.0, 1.0, 0.5, 0.5, 0.05, 0.05, 0.01)         # N·m·s/rad, ⚠ assumed
    coulomb: Sequence[float] = (1.0, 1.0, 0.5, 0.5, 0.05, 0.05, 0.01)         # N·m, ⚠ assumed
    coulomb_eps: float = 0.02                                                  # rad/s, smooths sign(v)
    rotor_inertia: Sequence[float] = (1.2e-4, 1.2e-4, 1.2e-4, 1.2e-4, 1.5e-5, 1.5e-5, 1.5e-5)  # kg·m² ⚠ assumed
    idle_brake: Sequence[float] = (0.02, 0.02, 0.02, 0.02, 0.005, 0.005, 0.005)  # motor N·m·s/rad when idle ⚠
    n56: float = arm.N56_LIBBARRETT
    boot_time: float = 0.3              # STAT 0 -> 2 after a wake (libbarrett waits 1 s, §3.2 step 4)
    # "libbarrett": the monitor table answers; "manual": only STAT and VERS (§3.1 ⚔)
    monitor_answers: str = "libbarrett"
    position_header: int = 0x80          # §4 advice: bit 7 = 1, bit 6 = 0
    # the wire (§1.1, §9): each frame takes 47 + 8·DLC bits at this rate (nominal, no stuff bits) and the pucks
    # answer this long after a request (§4: "about 75 µs", OWD); 0: every reply at once (a real bus carries the
    # frames itself: FakeWam sets it to 0)
    bit_rate: float = 1_000_000.0
    turnaround: float = 75e-6
    short_dlc: int = 4                   # DLC of 16-bit property replies
    # mechanical stops at the §8.2 values, widened to take in q0 (home J4 = 3.13 rests past the 3.1 value)
    stop_margin: float = 0.0
    limit_stiffness: float = 1.0e4       # stop spring, N·m/rad (reduced per joint where the step would not be stable)
    limit_damping_ratio: float = 0.5


class ArmDynamics:
    """The arm of :class:`~cts_ros.wam.sim.wam.SimWam` (a mixin: it uses the simulator's ``params``, ``pucks``,
    ``lock``, ``t``, ``_p_raw`` and ``_timers``)."""

    def _init_dynamics(self, model) -> None:
        """The model with the rotors' inertia, the friction and brake terms, the stops, the initial state.

        Raises:
            ValueError: the model has not 7 DOF, or ``sim_dt`` is too large for the friction and brake model.
        """
        pin = self._pin
        self._aba = pin.aba      # bound once: _step calls it every sim_dt
        # dynamics: reflected rotor inertia on the diagonal (pinocchio's armature, honoured by ABA/CRBA)
        self.model = model.copy() if hasattr(model, "copy") else model
        if self.model.nv != arm.DOF:
            raise ValueError(f"the WAM model needs 7 DOF, got {self.model.nv}")
        self.j2mp = arm.j2mp(self.params.n56)
        self._j2mpT = np.ascontiguousarray(self.j2mp.T)
        self._m2jp = np.linalg.inv(self.j2mp)
        jm = np.asarray(self.params.rotor_inertia, dtype=float)
        self.model.armature = np.diag(self.j2mp.T @ np.diag(jm) @ self.j2mp).copy()
        self.data = self.model.createData()
        self.brake = self.j2mp.T @ np.diag(np.asarray(self.params.idle_brake, float)) @ self.j2mp
        self._visc = np.asarray(self.params.viscous, float)
        self._coul = np.asarray(self.params.coulomb, float)
        self._inv_eps = 1.0 / self.params.coulomb_eps
        self._brake_m = np.asarray(self.params.idle_brake, float)
        self.q = np.asarray(self.params.q0, dtype=float).copy()
        self.v = np.zeros(arm.DOF)
        q0 = np.asarray(self.params.q0, dtype=float)
        self.lower = np.minimum(arm.JOINT_LOWER, q0) - self.params.stop_margin
        self.upper = np.maximum(arm.JOINT_UPPER, q0) + self.params.stop_margin
        # stop spring/damper per joint, kept inside the explicit integrator's stability bound (ω·dt < 1)
        m_diag = np.diag(pin.crba(self.model, self.data, q0)).copy()
        dt = self.params.sim_dt
        self.stop_k = np.minimum(self.params.limit_stiffness, 0.5 * m_diag / dt ** 2)
        self.stop_d = 2.0 * self.params.limit_damping_ratio * np.sqrt(self.stop_k * m_diag)
        # explicit damping (viscous, smoothed Coulomb, idle brake) is only stable for dt < 2·m/c per joint
        c = (np.asarray(self.params.viscous, float) + np.asarray(self.params.coulomb, float) / self.params.coulomb_eps
             + np.diag(self.brake))
        dt_max = float(np.min(2.0 * m_diag / np.maximum(c, 1e-12)))
        if dt > 0.8 * dt_max:
            raise ValueError(f"sim_dt {dt} too large for the friction/brake model (stable below {dt_max:.4f} s)")
        self.applied_joint_torque = np.zeros(arm.DOF)
        # the same per-joint constants as lists, for _step's plain-float arithmetic
        self._visc_l, self._coul_l = self._visc.tolist(), self._coul.tolist()
        self._upper_l, self._lower_l = self.upper.tolist(), self.lower.tolist()
        self._stop_k_l, self._stop_d_l = self.stop_k.tolist(), self.stop_d.tolist()

    def advance_to(self, t: float) -> None:
        """Integrate the arm up to time t (semi-implicit Euler at ``sim_dt``) and run the timed checks.

        Args:
            t: the time [s]; a remainder below one ``sim_dt`` is integrated on a later call.

        Raises:
            FloatingPointError: the integration diverged.
        """
        with self.lock:
            dt = self.params.sim_dt
            if self.t + dt <= t + 1e-12:
                self._integrate(t, dt)
            if t > self.t:   # keep the clock exact; the remainder is integrated on the next call
                self._timers(t)

    def _integrate(self, t: float, dt: float) -> None:
        """advance_to's steps: :meth:`_step` for every ``dt`` up to ``t``, the timers after each, with the state
        kept as Python floats from one step to the next (nothing else touches it meanwhile: the lock is held)."""
        aba, model, data, tanh, isfinite = self._aba, self.model, self.data, math.tanh, math.isfinite
        inv_eps, visc, coul = self._inv_eps, self._visc_l, self._coul_l
        up, lo, gt, lt = self._upper_l, self._lower_l, operator.gt, operator.lt
        v, q = self.v, self.q
        vl, ql = v.tolist(), q.tolist()
        inputs = None
        while self.t + dt <= t + 1e-12:
            # the pucks' state changes only when a frame arrives (never inside this loop) or a timer fires
            if inputs is None:
                inputs = self._motor_inputs()
                tau_m, brake, tau_ml = inputs
                self.applied_joint_torque = tau_m
            # one _step, written out: the same operations in the same order
            tau = [tm - c * x - k * tanh(x * inv_eps) for tm, c, k, x in zip(tau_ml, visc, coul, vl)]
            if brake is not None:
                tau = [tj - b for tj, b in zip(tau, (brake @ v).tolist())]
            if any(map(gt, ql, up)) or any(map(lt, ql, lo)):    # (the arm at rest lies on J2's stop)
                k, d = self._stop_k_l, self._stop_d_l
                for j in _JOINTS:
                    qj = ql[j]
                    if qj > up[j]:
                        vj = vl[j]
                        tau[j] -= k[j] * (qj - up[j]) + d[j] * (0.0 if vj < 0.0 else vj)     # max(vj, 0.0)
                    elif qj < lo[j]:
                        vj = vl[j]
                        tau[j] -= k[j] * (qj - lo[j]) + d[j] * (0.0 if vj > 0.0 else vj)     # min(vj, 0.0)
            # semi-implicit Euler as _step's, in numpy here: four ufunc calls cost less than two lists made arrays
            v = v + dt * aba(model, data, q, v, _array(tau))
            q = q + dt * v
            self.v, self.q = v, q
            vl, ql = v.tolist(), q.tolist()
            if not isfinite(sum(vl) + sum(ql)):
                raise FloatingPointError("the simulated arm diverged: reduce sim_dt")
            self.t += dt
            if self._timers():
                inputs = None

    def skip_to(self, t: float) -> None:
        """Jump the clock to t without integrating (the arm freezes): used when a slow host falls behind.

        Args:
            t: the time [s]; earlier than now: nothing happens.
        """
        with self.lock:
            if t > self.t:
                self._timers(t)
                self.t = t
                self._last_points = None

    def _cts(self) -> np.ndarray:
        key = self._cts_list()
        if key != self._cts_key:         # CTS is an EEPROM constant: built once (again only if a set changed it)
            self._cts_key, self._cts_arr = key, np.array(key, dtype=float)
        return self._cts_arr

    def _cts_list(self) -> list:
        """The 7 pucks' CTS as they are now (ints), read fresh: a host's set may change one."""
        return [p.props["CTS"] for p in self._puck_list]

    def motor_torque(self) -> np.ndarray:
        """Returns the motor torques the pucks apply now [N·m]: the packed command in TORQUE mode, clamped to MT."""
        out = np.zeros(arm.DOF)
        for i, p in enumerate(self.pucks.values()):
            if p.powered and p.stat == STAT_READY and p.props["MODE"] == MODE_TORQUE:
                mt = abs(p.props["MT"])
                out[i] = max(-mt, min(mt, p.torque_cmd)) / p.props["IPNM"]
        return out

    def _motor_inputs(self) -> tuple[np.ndarray, Optional[np.ndarray], list]:
        """(joint torque from the pucks' motor torques, the idle brake's joint damping matrix or None, the joint
        torque as a list) as the pucks are now: a puck in TORQUE mode applies its packed command clamped to MT; in
        IDLE/E-stop its motor windings brake resistively (§5 "Idle behaviour")."""
        tm = [0.0] * arm.DOF
        braking = None
        for i, p in enumerate(self._puck_list):
            props = p.props
            if p.powered and p.stat == STAT_READY and props["MODE"] == MODE_TORQUE:
                mt = abs(props["MT"])
                c = p.torque_cmd
                tm[i] = (-mt if c < -mt else mt if c > mt else c) / props["IPNM"]   # max(-mt, min(mt, c))
            else:
                if braking is None:
                    braking = [0.0] * arm.DOF
                braking[i] = 1.0
        tau = self._j2mpT @ np.array(tm)
        brake = None
        if braking is not None:
            brake = self._j2mpT @ ((self._brake_m * np.array(braking))[:, None] * self.j2mp)
        return tau, brake, tau.tolist()     # the list: _step's float arithmetic, once for all substeps

    def _step(self, dt: float, inputs: Optional[tuple] = None) -> None:
        tau_m, brake, tau_ml = self._motor_inputs() if inputs is None else inputs
        self.applied_joint_torque = tau_m
        v, q = self.v, self.q
        # the 7-element friction, stop and Euler terms in Python floats (cheaper than a dozen numpy calls; a float64
        # add or multiply rounds the same in either); ABA in C++
        vl, ql = v.tolist(), q.tolist()
        inv_eps, tanh = self._inv_eps, math.tanh
        tau = [t - c * x - k * tanh(x * inv_eps) for t, c, k, x in zip(tau_ml, self._visc_l, self._coul_l, vl)]
        if brake is not None:
            tau = [t - b for t, b in zip(tau, (brake @ v).tolist())]
        # mechanical stops: a stiff spring-damper outside the limits
        up, lo = self._upper_l, self._lower_l
        if any(map(operator.gt, ql, up)) or any(map(operator.lt, ql, lo)):
            k, d = self._stop_k_l, self._stop_d_l
            for j, (qj, vj) in enumerate(zip(ql, vl)):
                if qj > up[j]:
                    tau[j] -= k[j] * (qj - up[j]) + d[j] * max(vj, 0.0)
                elif qj < lo[j]:
                    tau[j] -= k[j] * (qj - lo[j]) + d[j] * min(vj, 0.0)
        a = self._aba(self.model, self.data, q, v, _array(tau)).tolist()
        # semi-implicit Euler: velocity first, then position with the new velocity (v + dt·a, q + dt·v elementwise)
        vl = [x + dt * y for x, y in zip(vl, a)]
        ql = [x + dt * y for x, y in zip(ql, vl)]
        self.v, self.q = _array(vl), _array(ql)
        # NaN or inf anywhere (inf - inf is NaN)
        if not math.isfinite(sum(vl) + sum(ql)):
            raise FloatingPointError("the simulated arm diverged: reduce sim_dt")

    # ------------------------------------------------------------------ the encoders

    def _all_raw_counts(self) -> list[int]:
        """Each puck's motor encoder count now, before its offset: round(motor angle · CTS / 2π)."""
        # per element in Python floats: the same product and quotient, and round() rounds half to even as np.rint
        two_pi = arm.TWO_PI
        return [round(m * c / two_pi) for m, c in zip((self.j2mp @ self.q).tolist(), self._cts_list())]

    def _raw_counts(self, p: SimPuck) -> int:
        raw = self._p_raw if self._p_raw is not None else self._all_raw_counts()
        return raw[p.node_id - 1]

    def counts(self) -> np.ndarray:
        """Returns what each puck's P currently reads (before the 22-bit packing)."""
        return np.array([self._raw_counts(p) + p.offset for p in self.pucks.values()])

