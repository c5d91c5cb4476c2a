"""The WAM driver's diagnostics: its state as plain data for /diagnostics. No ROS.

:class:`DriverDiagnostics` is the part of :class:`~cts_ros.wam.driver.WamDriver` that reports: bus, safety module,
each puck, the cycle time, missed and late replies, and how the reply deadline was chosen.
"""
from __future__ import annotations

import logging

import numpy as np

from . import protocol as pr

log = logging.getLogger('cts_ros.wam.driver')


class DriverDiagnostics:
    """The diagnostics of :class:`~cts_ros.wam.driver.WamDriver` (a mixin: it reads the driver's state)."""


    def _overspeed(self, why: str, now: float) -> None:
        """listen_only: an over-velocity reading is counted and logged (at most once a second), not a fault."""
        self.overspeed_warnings += 1
        self.last_overspeed = why
        if self._overspeed_logged is None or now - self._overspeed_logged >= 1.0:
            self._overspeed_logged = now
            log.warning("listen_only: %s (no fault: the driver sends no torque)", why)

    def diagnostics(self) -> dict:
        """Plain-data status for /diagnostics: bus, safety module, per puck, cycle time, missed replies.

        Returns:
            A dict of plain values (``state`` is FAULT, LISTEN_ONLY, RUNNING, CONFIGURED or UNCONFIGURED; ``pucks``
            one dict per puck).
        """
        tt = np.array(self.tick_times[-1000:]) if self.tick_times else np.zeros(1)
        state = "FAULT" if self.fault else ("LISTEN_ONLY" if self.cfg.listen_only and self.running else
                                             ("RUNNING" if self.running else
                                              ("CONFIGURED" if self.configured else "UNCONFIGURED")))
        return {
            "state": state,
            "fault": self.fault or "",
            "bus": self.bus_state,
            "safety_mode": pr.SAFETY_MODE_NAMES.get(self.safety_mode, str(self.safety_mode)),
            "safety_zero": self.safety_zero,
            "arm_active": bool(self.active),
            "puck1_mode": self.puck_mode,
            "watchdog_hold": self.watchdog_tripped,
            "held": self.held,
            "commands_ignored_holding": self.ignored_while_held,
            "overspeed_warnings": self.overspeed_warnings,
            "last_overspeed": self.last_overspeed,
            "rejected_commands": self.rejected,
            "last_rejection": self.last_reject or "",
            "missed_replies": int(sum(p.missed_total for p in self.pucks.values())),
            "late_replies": int(sum(p.late for p in self.pucks.values())),
            "extrapolated_ticks": self.extrapolated,
            "resent_torques": self.resent_torques,
            "reply_deadline_us": round(self.reply_deadline_s * 1e6, 1),
            "reply_deadline_from": self.reply_deadline_note,
            "position_dlc": self.position_dlc,
            "idled_uncontrolled": self.idled_uncontrolled,
            "safety_limits_reset": self.safety_limits_reset,
            "safety_ifault_sent": self.safety_ifault_sent,
            "gravity_model": "gravitycal mus" if self._calgrav is not None else (
                "urdf" if self._pin is not None else "none"),
            "puck7_poles": self.poles7,
            "corrupt_replies": int(sum(p.corrupt for p in self.pucks.values())),
            "unexpected_frames": self.unexpected,
            "cycle_time_median_us": float(np.median(tt) * 1e6),
            "cycle_time_p99_us": float(np.percentile(tt, 99) * 1e6),
            "ticks": self.ticks,
            "frames_sent": self.frames_sent,
            "pucks": [{"id": p.node_id, "vers": p.vers, "role": p.role, "stat": p.stat, "cts": p.cts,
                       "ipnm": p.ipnm, "mt": p.mt, "pidx": p.pidx, "groups": list(p.groups),
                       "missed_now": p.missed, "missed_total": p.missed_total, "late": p.late,
                       "corrupt": p.corrupt}
                      for p in self.pucks.values()],
        }
