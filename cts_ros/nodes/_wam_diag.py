"""The wam_driver node's /diagnostics message: the driver core's state as DiagnosticStatus entries (the driver, the
bus, the safety module, each puck). A mixin of :class:`cts_ros.nodes.wam_driver.WamDriverNode`."""
from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from .. import names


class DriverDiagnosticsMsg:
    """``/diagnostics`` of the driver node (a mixin: it uses the node's ``core``, counters and clock)."""

    def _publish_diag(self) -> None:
        self.diag_pub.publish(self.diagnostics_msg())

    def diagnostics_msg(self) -> DiagnosticArray:
        arr = DiagnosticArray()
        arr.header.stamp = self._stamp()
        if self.core is None:
            arr.status.append(DiagnosticStatus(level=DiagnosticStatus.STALE, name=names.DRIVER_STATUS,
                                               message="unconfigured", hardware_id="wam"))
            return arr
        d = self.core.diagnostics()
        level = DiagnosticStatus.ERROR if d["state"] == "FAULT" else (
            DiagnosticStatus.WARN if d["watchdog_hold"] or d["missed_replies"] else DiagnosticStatus.OK)

        def kv(dct):
            return [KeyValue(key=k, value=str(v)) for k, v in dct.items() if k != "pucks"]

        tt = self.core.tick_times[-500:]
        cost = float(np.median(tt)) if tt else math.nan
        extra = {"rate_measured_hz": round(self.rate_measured, 1), "overruns": self.overruns,
                 "sim_time": self.sim_clock is not None,
                 "commands_received": self.commands_received, "lockstep_timeouts": self.lockstep_timeouts,
                 "real_time_factor": round(self.rtf, 3) if self.sim_clock is not None else 1.0,
                 "sim_time_s": round(self.sim_clock.now(), 4) if self.sim_clock is not None else "",
                 "tick_cost_median_us": round(cost * 1e6, 1),
                 "holdable_rate_hz": round(min(1000.0, 0.9 / cost), 0) if cost > 0 else "",
                 "rate_held": bool(cost <= self.core.cfg.period) if cost > 0 else True,
                 "joint_states_published": self.js_published,
                 "poses_published": self.poses_published, "loop_exceptions": self.loop_exceptions,
                 "fault_stamp": "" if self.fault_stamp is None else f"{self.fault_stamp:.6f}",
                 "gravity_compensation": self.core.cfg.gravity_compensation,
                 "max_joint_step": self.core.cfg.max_joint_step, "parameters_pending": ", ".join(self._pending())}
        arr.status.append(DiagnosticStatus(level=level, name=names.DRIVER_STATUS, hardware_id="wam",
                                           message=d["fault"] or d["state"], values=kv({**d, **extra})))
        bus_level = DiagnosticStatus.OK if d["bus"] == "ok" else DiagnosticStatus.ERROR
        arr.status.append(DiagnosticStatus(level=bus_level, name=names.BUS_STATUS, hardware_id="wam",
                                           message=d["bus"], values=kv({"interface": self.p("can_interface"),
                                                                        "channel": self.p("can_channel"),
                                                                        "frames_sent": d["frames_sent"]})))
        s_level = {"ACTIVE": DiagnosticStatus.OK, "IDLE": DiagnosticStatus.WARN}.get(d["safety_mode"],
                                                                                       DiagnosticStatus.ERROR)
        arr.status.append(DiagnosticStatus(level=s_level, name=names.SAFETY_STATUS, hardware_id="wam",
                                           message=d["safety_mode"], values=kv({"zero": d["safety_zero"],
                                                                                "arm_active": d["arm_active"]})))
        for p in d["pucks"]:
            lv = DiagnosticStatus.OK if p["missed_now"] == 0 else DiagnosticStatus.WARN
            arr.status.append(DiagnosticStatus(level=lv, name=names.puck_status(p['id']), hardware_id="wam",
                                               message=f"missed {p['missed_total']}", values=kv(p)))
        return arr
