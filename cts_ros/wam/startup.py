"""The WAM driver's start-up over the puck protocol (§3.2 of the WAM CAN fact sheet, barrett-wam-can.md). No ROS.

libbarrett's sequence: enumerate pucks 1-7 and the safety module (STAT, ROLE, VERS), wake the ones still in
monitor firmware, check that every puck agrees on the P and T property numbers, read each puck's constants
(CTS, IPNM, MT, PIDX, groups), check the groups the driver sends to (§1.4), read the safety module's state, idle
the WAM, build the transmission, define the home position if asked to (§3.2 step 8) and read the first pose.

:class:`Startup` holds those steps as methods of :class:`~cts_ros.wam.driver.WamDriver`, which inherits them: they
read and write the driver's own state (its bus, clock, pucks and transmission).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..errors import ConfigureError, ProtocolError
from . import arm
from . import protocol as pr
from .config import joint_array
from . import timing
from .properties import (PuckType, PropertyTable, ROLE_OPT_JOINT_ENCODER, STAT_READY, STAT_RESET, effective_type,
                         table_for)

log = logging.getLogger(__name__)


@dataclass
class PuckInfo:
    """What the driver knows of one node (a motor puck or the safety module): read at start-up, counted after."""

    node_id: int
    vers: int = -1
    role: int = -1
    stat: int = -1
    table: Optional[PropertyTable] = None
    cts: int = arm.DEFAULT_CTS
    ipnm: int = arm.DEFAULT_IPNM
    mt: int = pr.MAX_PUCK_TORQUE
    pidx: int = 0
    groups: tuple = ()
    counts: Optional[int] = None
    missed: int = 0           # consecutive ticks without a reply
    missed_total: int = 0
    corrupt: int = 0
    jump_candidate: Optional[int] = None
    t_counts: Optional[float] = None   # the sample time (its request's) of ``counts``
    rate: float = 0.0                  # counts/s: the last finite difference (held while a reply is missing)
    late: int = 0                      # replies that came after the tick's deadline


class Startup:
    """The start-up half of :class:`~cts_ros.wam.driver.WamDriver` (a mixin: it uses the driver's ``bus``,
    ``cfg``, ``clock``, ``sleep``, ``pucks``, ``safety``, ``_send`` and the cycle's ``begin_tick``/``collect``)."""

    def _drain(self) -> None:
        while self.bus.recv(timeout=0.0) is not None:
            pass

    def _read(self, node: PuckInfo, prop_name: str, table: Optional[PropertyTable] = None) -> Optional[int]:
        """Get one property, waiting for the reply on the node's group-6 ID; None when it never answers."""
        table = table or node.table or table_for(PuckType.UNKNOWN)
        prop = table.number(prop_name)
        want = pr.property_reply_id(node.node_id)
        for _ in range(self.cfg.retries):
            self._send(pr.get_request(node.node_id, prop))
            deadline = self.clock() + self.cfg.reply_timeout
            # a simulated clock stands still here: wait for the reply in wall time (reply_wall_wait)
            wall_end = None if self.reply_wall_wait is None else time.monotonic() + self.reply_wall_wait
            while True:
                remaining = deadline - self.clock()
                if remaining <= 0:
                    break
                msg = self.bus.recv(timeout=remaining)
                if msg is None:
                    if wall_end is not None and time.monotonic() < wall_end:
                        continue
                    break
                if msg.arbitration_id != want or msg.is_extended_id:
                    continue
                try:
                    got, value = pr.decode_property_value(bytes(msg.data))
                except ProtocolError:
                    continue
                if got == prop:
                    return value
        return None

    def _need(self, node: PuckInfo, prop_name: str, table: Optional[PropertyTable] = None) -> int:
        v = self._read(node, prop_name, table)
        if v is None:
            raise ConfigureError(f"node {node.node_id} did not answer {prop_name}")
        return v

    def _set(self, node_id: int, prop: int, value: int, group: bool = False) -> None:
        self._send(pr.set_request(node_id, prop, value, group=group))

    # ------------------------------------------------------------------ start-up (§3.2)

    def configure(self) -> None:
        """Find pucks 1-7 and the safety module, wake them, read their tables and constants (§3.2).

        Leaves the pucks idle (unless ``listen_only``) and the first pose measured; :meth:`start` may follow.

        Raises:
            ConfigureError: a node is missing, silent, of the wrong kind or firmware, its groups are wrong (and
                ``fix_groups`` is off), the arm is not zeroed, or the bus failed; ``configured`` is then False.
        """
        try:
            self._configure()
        except ConfigureError:
            self.configured = False
            raise
        except Exception as e:  # noqa: BLE001 - a bus error during start-up is a failed configure
            self.configured = False
            raise ConfigureError(f"bus error during configure: {e}") from e

    def _configure(self) -> None:
        cfg = self.cfg
        self.bus_state = "ok"
        self._drain()
        nodes = [*self.pucks.values(), self.safety]
        self._enumerate(nodes)
        self._wake([n for n in nodes if n.stat == STAT_RESET])
        self._check_types(nodes)
        self._read_constants()
        self._check_groups()
        # 5. safety module state; as libbarrett's SafetyModule does whenever it connects, its limits back to the
        # EEPROM values (§3.2 step 11: a previous program's TL2 is not followed)
        s = self.safety
        self.safety_mode = self._need(s, "MODE")
        self.safety_zero = self._need(s, "ZERO")
        if cfg.safety_reset_on_connect and not cfg.listen_only:
            self._reset_safety_limits()
        self.tl2 = self._need(s, "TL2")
        self.vl2 = self._need(s, "VL2")
        # 6. idle the WAM (§3.2 step 6); a listener leaves the arm's state alone
        if not cfg.listen_only:
            self._set(cfg.position_group, self.pucks[1].table.number("MODE"), pr.MODE_IDLE, group=True)
        # 7. transforms
        ipnm = np.array([p.ipnm for p in self.pucks.values()], dtype=float)
        cts = np.array([p.cts for p in self.pucks.values()], dtype=float)
        lim = np.array([min(abs(p.mt), pr.MAX_PUCK_TORQUE, max(0, self.tl2 - 1)) for p in self.pucks.values()], float)
        self.tr = arm.Transmission(cts=cts, ipnm=ipnm, n56=cfg.n56, puck_limit=lim)
        # 8. zeroing
        if self.safety_zero != 1:
            if not cfg.define_home_if_unzeroed or cfg.listen_only:
                raise ConfigureError("the arm is not zeroed (safety ZERO != 1): put it in the home pose and "
                                     "configure with define_home_if_unzeroed, or zero it with libbarrett")
            self._define_home()
        if cfg.safety_reset_on_connect and not cfg.listen_only:
            # libbarrett's LowLevelWam constructor (§3.2 step 10): motion while no program ran must not trip a
            # velocity fault at the first position reply
            self._set(s.node_id, s.table.number("IFAULT"), self.cfg.ifault_on_define)
            self.safety_ifault_sent = True
            self.sleep(cfg.safety_spacing)
        self._drain()
        self._set_reply_deadline()
        # one position read so that the first tick has a measured pose
        self.configured = True
        self._initial_read()

    def _reset_safety_limits(self) -> None:
        """VL1, VL2, TL1, TL2 to their EEPROM values: DEF = property, then LOAD = property (LB resetProperty), at
        least 10 ms apart (§7.1), each followed by a read of the property (libbarrett's blocking set)."""
        s = self.safety
        t = s.table
        for name in ("VL1", "VL2", "TL1", "TL2"):
            self._set(s.node_id, t.number("DEF"), t.number(name))
            self.sleep(self.cfg.safety_spacing)
            self._set(s.node_id, t.number("LOAD"), t.number(name))
            self.sleep(self.cfg.safety_spacing)
            self._need(s, name)
        self.safety_limits_reset = True

    def _set_reply_deadline(self) -> None:
        """The tick's wait for the position replies: from the protocol's timing (cts_ros.wam.timing, §9) for the
        replies' DLC (6 when a puck reports a joint encoder), or ``reply_deadline`` x period when that is set."""
        cfg = self.cfg
        dlc = 6 if any(p.role >= 0 and p.role & ROLE_OPT_JOINT_ENCODER for p in self.pucks.values()) else 3
        self.position_dlc = dlc
        if cfg.reply_deadline > 0:
            self.reply_deadline_s = cfg.reply_deadline * cfg.period
            self.reply_deadline_note = "reply_deadline x period"
            return
        self.reply_deadline_s, warn = timing.reply_deadline(cfg.period, dlc, cfg.reply_margin, len(self.pucks))
        self.reply_deadline_note = warn or "protocol"
        if warn:
            log.warning("%s", warn)

    def _enumerate(self, nodes: list) -> None:
        """1. STAT, ROLE, VERS of every node, from the table common to all firmware."""
        unknown = table_for(PuckType.UNKNOWN)
        for n in nodes:
            stat = self._read(n, "STAT", unknown)
            if stat is None:
                what = "safety module" if n is self.safety else "puck"
                raise ConfigureError(f"{what} {n.node_id} is missing or silent (no reply to STAT)")
            n.stat = stat
            n.role = self._need(n, "ROLE", unknown)
            n.vers = self._need(n, "VERS", unknown)

    def _wake(self, sleeping: list) -> None:
        """2. Wake every node still in monitor firmware, 10 ms apart, then wait and check STAT = 2 (§3.2 step 4)."""
        if not sleeping:
            return
        cfg = self.cfg
        unknown = table_for(PuckType.UNKNOWN)
        mon = table_for(PuckType.MONITOR)
        for n in sleeping:
            self._set(n.node_id, mon.number("STAT"), STAT_READY)
            self.sleep(cfg.wake_spacing)
        self.sleep(cfg.wake_wait)
        self._drain()   # pucks may send start-up frames (§7.4)
        for n in sleeping:
            stat = self._read(n, "STAT", unknown)
            if stat != STAT_READY:
                raise ConfigureError(f"node {n.node_id} did not wake: STAT = {stat} after {cfg.wake_wait} s")
            n.stat = stat
            n.vers = self._need(n, "VERS", unknown)
            n.role = self._need(n, "ROLE", unknown)

    def _check_types(self, nodes: list) -> None:
        """Every node ready and of its kind (pucks 1-7 motor pucks, node 10 the safety module); its table."""
        for n in nodes:
            if n.stat != STAT_READY:
                raise ConfigureError(f"node {n.node_id} reports STAT {n.stat} (1 = error)")
            try:
                ptype = effective_type(n.stat, n.role)
            except ValueError as e:
                raise ConfigureError(f"node {n.node_id}: {e}") from e
            want = PuckType.SAFETY if n is self.safety else PuckType.MOTOR
            if ptype is not want:
                raise ConfigureError(f"node {n.node_id} has ROLE {n.role:#x} ({ptype.value}), expected {want.value}")
            n.table = table_for(ptype, n.vers)

    def _read_constants(self) -> None:
        """3. The property numbers of P and T (§3.2 step 5), 4. each puck's constants, and the wrist check."""
        p_nums = {p.table.get("P") for p in self.pucks.values()}
        t_nums = {p.table.get("T") for p in self.pucks.values()}
        if len(p_nums) != 1 or len(t_nums) != 1 or None in p_nums or None in t_nums:
            raise ConfigureError(f"pucks disagree on the numbers of P/T ({p_nums}/{t_nums}): mixed firmware")
        self.p_prop, self.t_prop = p_nums.pop(), t_nums.pop()
        for p in self.pucks.values():
            p.cts = self._need(p, "CTS")
            p.ipnm = self._need(p, "IPNM")
            p.mt = self._need(p, "MT")
            p.pidx = self._need(p, "PIDX")
            p.groups = (self._need(p, "GRPA"), self._need(p, "GRPB"), self._need(p, "GRPC"))
            if p.cts <= 0 or p.ipnm <= 0:
                raise ConfigureError(f"puck {p.node_id} reports CTS {p.cts} / IPNM {p.ipnm}")
        # libbarrett's test (LB product_manager.cpp foundWam7Wrist / foundWam7Gimbals): puck 7's POLES, 6 the
        # wrist (wam7w), 8 the Gimbals handle (wam7g); any other value is no WAM it knows
        poles = self._need(self.pucks[self.cfg.puck_ids[-1]], "POLES")
        self.poles7 = poles
        if poles == 8:
            raise ConfigureError("puck 7 has 8 poles: a Gimbals handle (wam7g), not the 7-DOF wrist")
        if poles != 6:
            raise ConfigureError(f"puck 7 reports POLES = {poles}: not the 7-DOF wrist (6) that libbarrett "
                                 f"recognises (§1.3)")

    def _check_groups(self) -> None:
        cfg = self.cfg
        problems = []
        for p in self.pucks.values():
            torque_group = cfg.lower_group if p.node_id <= 4 else cfg.upper_group
            if cfg.position_group not in p.groups or torque_group not in p.groups:
                problems.append(f"puck {p.node_id} groups {p.groups} lack {cfg.position_group}/{torque_group}")
            if not 1 <= p.pidx <= 4:
                problems.append(f"puck {p.node_id} PIDX {p.pidx}")
        for members in ([1, 2, 3, 4], [5, 6, 7]):
            slots = [self.pucks[i].pidx for i in members]
            if len(set(slots)) != len(slots):
                problems.append(f"pucks {members} share PIDX slots {slots}")
        if not problems:
            return
        if not cfg.fix_groups or cfg.listen_only:
            raise ConfigureError("puck groups do not match the driver's (§1.4): " + "; ".join(problems))
        for p in self.pucks.values():   # OWD's layout: A/B/C = 0/1|2/4, PIDX 1-4 / 1-3
            t = p.table
            lower = p.node_id <= 4
            self._set(p.node_id, t.number("GRPB"), cfg.lower_group if lower else cfg.upper_group)
            self._set(p.node_id, t.number("GRPC"), cfg.position_group)
            self._set(p.node_id, t.number("PIDX"), p.node_id if lower else p.node_id - 4)
        self.sleep(0.01)
        for p in self.pucks.values():
            p.pidx = self._need(p, "PIDX")
            p.groups = (self._need(p, "GRPA"), self._need(p, "GRPB"), self._need(p, "GRPC"))

    def _define_home(self) -> None:
        """libbarrett's definePosition (§3.2 step 8): IFAULT, P = home counts per puck, then ZERO = 1."""
        s = self.safety
        self._set(s.node_id, s.table.number("IFAULT"), self.cfg.ifault_on_define)
        self.sleep(self.cfg.safety_spacing)
        counts = self.tr.joint_to_counts(joint_array(self.cfg.home))
        for p, c in zip(self.pucks.values(), counts):
            self._set(p.node_id, p.table.number("P"), int(c))
        self._set(s.node_id, s.table.number("ZERO"), 1)
        self.sleep(self.cfg.safety_spacing)
        self.safety_zero = self._read(s, "ZERO")

    def _initial_read(self) -> None:
        got: dict[int, int] = {}
        now = self.clock()
        for _ in range(self.cfg.retries):
            now = self.clock()
            self.begin_tick(now, poll=False)
            self.collect(now + self.cfg.reply_timeout)
            got.update(self._got)
            if len(got) == len(self.pucks):
                break
        self._got = got
        if not self._all_in():
            missing = [i for i in self.pucks if i not in got]
            raise ConfigureError(f"pucks {missing} did not answer the position request")
        self._update_measurement(now, first=True)

