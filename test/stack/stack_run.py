"""Helpers of the full-stack tests (test_demo.py): the demo's output read line by line, and what its rosbag2
recording saw on the topics."""
from __future__ import annotations

import re
import subprocess
import threading
import time
from pathlib import Path

import numpy as np

from cts_ros.names import CONTROLLER_STATUS_TOPIC, DIAGNOSTICS, DRIVER_STATUS, JOINT_COMMANDS, JOINT_STATES, OBSTACLES


class DemoOutput:
    """A process's merged stdout/stderr, read in a thread; wait for a line matching a pattern."""

    def __init__(self, p: subprocess.Popen) -> None:
        self.p, self.lines, self.done, self.cv = p, [], False, threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.p.stdout:
            with self.cv:
                self.lines.append(line.rstrip("\n"))
                self.cv.notify_all()
        with self.cv:
            self.done = True
            self.cv.notify_all()

    def text(self) -> str:
        with self.cv:
            return "\n".join(self.lines)

    def wait_for(self, pattern: str, timeout: float) -> re.Match | None:
        end = time.monotonic() + timeout
        rx = re.compile(pattern)
        with self.cv:
            seen = 0
            while True:
                for s in self.lines[seen:]:
                    m = rx.search(s)
                    if m:
                        return m
                seen = len(self.lines)
                left = end - time.monotonic()
                if self.done or left <= 0:
                    return None
                self.cv.wait(timeout=min(left, 1.0))


def read_bag(path: Path) -> dict:
    """joint_states as (header stamp, names, positions), joint_commands, the controller's status (its ~/status,
    typed), the driver's diagnostics (key/values, with its level and message), and the count of obstacles
    messages."""
    import json

    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    out: dict = {"joint_states": [], "joint_commands": [], "controller": [], "driver": [], "obstacles": 0}
    with Reader(path) as r:
        for conn, _, raw in r.messages():
            m = store.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == JOINT_STATES:
                out["joint_states"].append((m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, list(m.name),
                                            np.array(m.position, dtype=float)))
            elif conn.topic == JOINT_COMMANDS:
                out["joint_commands"].append(np.array(m.data, dtype=float))
            elif conn.topic == DIAGNOSTICS:
                for st in m.status:
                    kv = {v.key: v.value for v in st.values}
                    if st.name == DRIVER_STATUS:
                        level = st.level if isinstance(st.level, int) else int.from_bytes(st.level, "little")
                        out["driver"].append({**kv, "level": level, "message": st.message})
            elif conn.topic == CONTROLLER_STATUS_TOPIC:
                out["controller"].append(json.loads(m.data))
            elif conn.topic == OBSTACLES:
                out["obstacles"] += 1
    return out


def measured_clearance(scenario: str, states: list) -> tuple[np.ndarray, np.ndarray]:
    """The measured configurations (in the scenario's joint order) and H* of each, computed here from the
    recorded joint_states, not taken from the controller's or the demo's word."""
    from cts_ros.core.distance import DistanceField
    from cts_ros.core.scenario import load_scenario

    sc = load_scenario(scenario)
    names = list(sc.robot.joint_names)
    field = DistanceField(sc.robot, sc.obstacles)
    qs = np.array([pos[[nm.index(n) for n in names]] for _, nm, pos in states])
    return qs, np.array([field.hstar(q) for q in qs])
