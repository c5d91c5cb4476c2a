"""The demo's verdict for a person (the printed summary) and for tools (summary.json beside the plots)."""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from ..cli.common import json_safe


def fmt_value(x, unit: str = "", nd: int = 4) -> str:
    """A figure for the summary: ``nd`` significant digits and ``unit``; "n/a" for nan or inf."""
    if isinstance(x, float):
        return "n/a" if not math.isfinite(x) else f"{x:.{nd}g}{unit}"
    return f"{x}{unit}"


def print_summary(res: dict, success: bool, why: str, out: Path, part: str = "") -> None:
    """The summary a person reads at the end of a run (tests match some of its lines)."""
    p = print
    p("\n=== cts_demo summary ===")
    p(f"success:              {'yes' if success else 'NO'} ({why})")
    if part and not success:
        p(f"failed part:          {part}")
    p(f"controller final:     {res.get('final_state')} {res.get('final_reason', '')}".rstrip())
    p(f"goal reached:         {res.get('goal_reached')} "
      f"(final error {fmt_value(res.get('final_position_error', math.nan), ' m')}, "
      f"{fmt_value(res.get('final_orientation_error', math.nan), ' rad')})")
    p(f"measured final tip:   {fmt_value(res.get('measured_final_position_error', math.nan), ' m')}, "
      f"{fmt_value(res.get('measured_final_orientation_error', math.nan), ' rad')} from the goal (joint_states)")
    p(f"min clearance H*:     {fmt_value(res.get('min_clearance', math.nan), ' m')} over the run, "
      f"{fmt_value(res.get('min_clearance_task', math.nan), ' m')} in the task (from joint_states)")
    p(f"max task error:       {fmt_value(res.get('max_position_error', math.nan), ' m')} off the line, "
      f"{fmt_value(res.get('max_orientation_error', math.nan), ' rad')} (measured tip, task phase)")
    per = ", ".join(f"{a:.1f}-{b:.1f} s (behaviour {c})" for a, b, c in res.get("periods", []))
    p(f"self-motion periods:  {res.get('self_motion_periods', 0)}" + (f": {per}" if per else ""))
    sm = res.get("smoothness") or {}
    if sm:
        p(f"command smoothness:   peak joint acceleration {fmt_value(sm.get('max_acceleration', math.nan))}, "
          f"at switches {fmt_value(sm.get('switch_max_acceleration', math.nan))}, away "
          f"{fmt_value(sm.get('away_max_acceleration', math.nan))} rad/step²; jerk "
          f"{fmt_value(sm.get('max_jerk', math.nan))}, at switches {fmt_value(sm.get('switch_max_jerk', math.nan))} "
          f"rad/step³ ({len(sm.get('switches', []))} switches, window {sm.get('window')} steps)")
    tr = res.get("obstacle_track")
    if tr:
        moved = ", ".join(f"{x:.3g}" for x in tr.get("max_displacement", []))
        p(f"moving obstacles:     {tr.get('messages')} poses recorded, "
          f"{fmt_value(tr.get('t_first', math.nan), ' s')}-{fmt_value(tr.get('t_last', math.nan), ' s')}, "
          f"moved {moved} m (clearance against them)")
    p(f"phases:               approach until {fmt_value(res.get('task_start_s', math.nan), ' s')}, task until "
      f"{fmt_value(res.get('task_end_s', math.nan), ' s')}")
    p(f"control loop:         period mean {fmt_value(res.get('loop_period_mean_ms', math.nan), ' ms')}, max "
      f"{fmt_value(res.get('loop_period_max_ms', math.nan), ' ms')}, "
      f"compute max {fmt_value(res.get('loop_compute_max_ms', math.nan), ' ms')}, "
      f"overruns {res.get('overruns', 0)}, skipped {res.get('skipped_ticks', 0)}, decision waits "
      f"{res.get('decision_wait_ticks', 0)} ticks")
    p(f"topics (task phase):  joint_commands {fmt_value(res.get('command_rate_hz', math.nan), ' Hz')}, joint_states "
      f"{fmt_value(res.get('state_rate_hz', math.nan), ' Hz')} "
      f"({res.get('joint_commands', 0)} / {res.get('joint_states', 0)} messages)")
    p(f"wam_driver:           {res.get('driver_state')}, "
      f"{fmt_value(res.get('driver_rate_hz', math.nan), ' Hz')}, cycle p99 "
      f"{fmt_value(res.get('driver_cycle_p99_us', math.nan), ' us')}, "
      f"rejected commands {res.get('driver_rejected_commands', 0)}, "
      f"missed replies {res.get('driver_missed_replies', 0)}")
    if "real_time_factor" in res:
        cpu = ", ".join(f"{k} {v:.3g}" for k, v in res.get("cpu_per_sim_second", {}).items())
        p(f"simulated time:       real-time factor {fmt_value(res['real_time_factor'], '', 3)} "
          f"({fmt_value(res['sim_seconds'], ' s', 4)} simulated in {fmt_value(res['wall_seconds'], ' s', 4)} wall)")
        p(f"CPU per simulated s:  {cpu}")
    p(f"inputs refused:       obstacles {res.get('rejected_obstacles', 0)} (controller), commands "
      f"{res.get('driver_rejected_commands', 0)} (wam_driver)")
    p(f"output:               {out}")


def write_summary(path: Path, res: dict, success: bool, why: str, part: str, args: argparse.Namespace) -> None:
    """The summary as JSON beside the plots (tools/results_table.py --full-stack reads it); nan -> null, also in
    nested values (cpu_per_sim_second), so that the file is strict JSON."""
    data = {"scenario": args.scenario, "method": args.method or "", "bus": args.bus or "", "success": bool(success),
            "why": why, "failed_part": part or "", **json_safe(res)}
    try:
        path.write_text(json.dumps(data, indent=1, default=str) + "\n")
    except OSError as exc:
        print(f"cts_demo: summary.json not written: {exc}", file=sys.stderr)

