"""The demo's recorder: a node that publishes the scenario's obstacles and keeps what it sees on the stack's topics
as serialized messages on simulated time, and the rosbag2 written from them."""
from __future__ import annotations

import json
import shutil
import struct
from dataclasses import dataclass, field
from pathlib import Path

from ..cli.common import obstacle_poses
from ..names import CONTROLLER_STATUS_TOPIC, DIAGNOSTICS, DRIVER_STATUS, JOINT_COMMANDS, JOINT_STATES, OBSTACLES
from .processes import CostMeter

# what the demo records (and its rosbag2 holds), with the message types
TOPICS = {JOINT_STATES: "sensor_msgs/msg/JointState", JOINT_COMMANDS: "std_msgs/msg/Float64MultiArray",
          DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray", OBSTACLES: "geometry_msgs/msg/PoseArray",
          CONTROLLER_STATUS_TOPIC: "std_msgs/msg/String"}


@dataclass
class Recording:
    """What the demo saw, on simulated time: each topic's messages as (ns, CDR bytes), the controller's status
    (``~/status``, typed values) and the driver's diagnostics (key values, strings) as (s, dict)."""

    raw: dict[str, list[tuple[int, bytes]]] = field(default_factory=lambda: {t: [] for t in TOPICS})
    ctl: list[tuple[float, dict]] = field(default_factory=list)  # (t, the controller's ~/status)
    drv: list[tuple[float, dict]] = field(default_factory=list)


def _kv(status) -> dict:
    return {v.key: v.value for v in status.values}


class DemoNode:
    """The demo's own node: publishes the scenario's obstacles, records the stack's topics (a Recording)."""

    def __init__(self, scenario) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.serialization import deserialize_message, serialize_message
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, String

        # the stack runs on the simulation's clock: so does the demo. Its time axis is simulated time, stamped
        # messages placed on it by their header stamps, not by when a (possibly backlogged) queue delivered them;
        # its "now" is the newest stamp it has seen (joint states at every tick, diagnostics while the driver
        # reports a fault). That costs nothing per message; following /clock (use_sim_time) would put a 500 Hz
        # callback into the recorder's process, the stack's third busiest
        self.node = Node("cts_demo")
        self._sim_ns = 0
        self.rec = Recording()
        self._deser, self._ser, self._Diag, self._String = (deserialize_message, serialize_message, DiagnosticArray,
                                                            String)
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for topic, typ in ((JOINT_STATES, JointState), (JOINT_COMMANDS, Float64MultiArray)):
            self.node.create_subscription(typ, topic, self._recorder(topic), deep, raw=True)
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diag,
                                      QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        self.node.create_subscription(String, CONTROLLER_STATUS_TOPIC, self._on_status,
                                      QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        # the scenario's obstacles, shape centres in the base frame, by index of the controller's obstacle_shapes;
        # moving ones come from the stack's obstacle_player (its own process, as a tracker): recorded here
        self.moving = scenario.world() is not None
        if self.moving:
            self.node.create_subscription(PoseArray, OBSTACLES, self._recorder(OBSTACLES),
                                          QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        else:
            self.obs_pub = self.node.create_publisher(PoseArray, OBSTACLES,
                                                      QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
            self.obstacles = PoseArray()
            self.obstacles.header.frame_id = scenario.robot.base_frame
            self.obstacles.poses = obstacle_poses(scenario.obstacles)
            self.node.create_timer(0.5, self.publish_obstacles)
        self.cost = CostMeter(self)

    def now_ns(self) -> int:
        """Simulated time, ns: the newest stamp seen (0 before the first)."""
        return self._sim_ns

    def sim_now(self) -> float:
        """Simulated time, s."""
        return self._sim_ns * 1e-9

    def publish_obstacles(self) -> None:
        ns = self._sim_ns
        self.obstacles.header.stamp.sec, self.obstacles.header.stamp.nanosec = ns // 10**9, ns % 10**9
        self.obs_pub.publish(self.obstacles)
        self.rec.raw[OBSTACLES].append((ns, self._ser(self.obstacles)))

    def _recorder(self, topic: str):
        buf = self.rec.raw[topic]
        if topic not in (JOINT_STATES, OBSTACLES):   # unstamped (joint_commands): placed at the newest stamp seen
            return lambda data: buf.append((self._sim_ns, bytes(data)))
        clock = topic == JOINT_STATES  # the demo's "now": the arm's stamps
        le, be = struct.Struct("<iI").unpack_from, struct.Struct(">iI").unpack_from

        def record(data: bytes) -> None:
            # the header stamp straight from the CDR bytes (4-byte encapsulation, its byte 1 the endianness,
            # then sec, nanosec)
            sec, nsec = (le if data[1] & 1 else be)(data, 4)
            ns = sec * 10**9 + nsec
            if clock and ns > self._sim_ns:
                self._sim_ns = ns
            buf.append((ns, bytes(data)))
        return record

    def _on_diag(self, data: bytes) -> None:
        msg = self._deser(data, self._Diag)
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        if ns > self._sim_ns:
            self._sim_ns = ns
        now = self.now_ns()
        self.rec.raw[DIAGNOSTICS].append((now, bytes(data)))
        t = stamp if stamp > 0 else now * 1e-9
        for st in msg.status:
            if st.name == DRIVER_STATUS:
                self.rec.drv.append((t, {**_kv(st), "message": st.message}))

    def _on_status(self, data: bytes) -> None:
        """The controller's ~/status (JSON), placed at its own stamp (simulated time)."""
        d = json.loads(self._deser(data, self._String).data)
        stamp = d.get("stamp") or 0.0
        ns = int(round(stamp * 1e9))
        if ns > self._sim_ns:
            self._sim_ns = ns
        self.rec.raw[CONTROLLER_STATUS_TOPIC].append((ns if ns > 0 else self._sim_ns, bytes(data)))
        self.rec.ctl.append((stamp if stamp > 0 else self.sim_now(), d))


def read_bag(path: Path) -> Recording:
    """A Recording from a rosbag2 that ``write_bag`` wrote: each topic's messages as they were kept, the
    controller's status and the driver's diagnostics read again from them, so that a run can be analysed again
    (``analysis.analyse``) without running it again."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader
    from std_msgs.msg import String

    rec = Recording()
    with Reader(path) as r:
        for conn, t, data in r.messages():
            if conn.topic not in rec.raw:
                continue
            data = bytes(data)
            rec.raw[conn.topic].append((int(t), data))
            if conn.topic == CONTROLLER_STATUS_TOPIC:
                d = json.loads(deserialize_message(data, String).data)
                rec.ctl.append((d.get("stamp") or t * 1e-9, d))
            elif conn.topic == DIAGNOSTICS:
                msg = deserialize_message(data, DiagnosticArray)
                stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                for st in msg.status:
                    if st.name == DRIVER_STATUS:
                        rec.drv.append((stamp if stamp > 0 else t * 1e-9, {**_kv(st), "message": st.message}))
    # the bag orders by time; the recording kept arrival order, which analysis sorts where it matters
    rec.ctl.sort(key=lambda x: x[0])
    rec.drv.sort(key=lambda x: x[0])
    return rec


def write_bag(rec: Recording, path: Path) -> int:
    """rosbag2 (sqlite3, Jazzy types) of what was seen on the topics; replayable with `ros2 bag play`."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    n = 0
    if path.is_dir() and ((path / "metadata.yaml").exists() or not any(path.iterdir())):
        shutil.rmtree(path)  # an earlier run's bag in the same --out: replace it (rosbags never overwrites)
    with Writer(path, version=8) as w:
        for topic, typ in TOPICS.items():
            msgs = rec.raw[topic]
            if not msgs:
                continue
            conn = w.add_connection(topic, typ, typestore=store)
            for t, data in msgs:
                # the simulated time the demo placed it at (its header stamp, else the newest stamp seen); the
                # bytes are rclpy's CDR as received
                w.write(conn, t, data)
                n += 1
    return n
