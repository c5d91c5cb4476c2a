"""The WAM driver's feedback: the pucks' replies decoded into joint positions and a filtered velocity. No ROS.

:class:`Feedback` is the part of :class:`~cts_ros.wam.driver.WamDriver` that the cycle calls for every received
frame (the per-frame fast path: a packed position reply, §4, is decoded by hand) and once per tick to fold the
replies into ``q`` and ``v`` (libbarrett's first-order low-pass on the finite difference, §4 / §8.5).
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import ProtocolError
from . import arm
from . import protocol as pr

_decode_22bit = pr.decode_22bit     # looked up once: the per-frame path


class Feedback:
    """Position and status replies into the state of :class:`~cts_ros.wam.driver.WamDriver` (a mixin: it uses
    the driver's ``pucks``, ``safety``, ``cfg``, ``tr`` and the tick's ``_got``)."""

    def _on_frame(self, msg) -> None:
        """One received frame: a position reply (decoded, jump-filtered), a status reply, or an error frame."""
        if msg.is_error_frame:
            # SocketCAN error class in the ID: 0x40 = CAN_ERR_BUSOFF
            if msg.arbitration_id & 0x40:
                self.bus_state = "bus-off"
                if self.running:
                    self._trip("CAN bus-off")
            else:
                self.bus_state = f"error frame (class {msg.arbitration_id:#x})"
            return
        if msg.is_extended_id:
            self.unexpected += 1
            return
        p = self._position_ids.get(msg.arbitration_id)
        if p is not None:                    # a packed position reply from one of our pucks (group 3, §4)
            data = msg.data
            if len(data) != 3 and len(data) != 6:
                p.corrupt += 1               # pr.decode_position's ProtocolError
                return
            # the motor encoder, by the codec's decoder (§4: bits 7-6 of byte 0 ignored, bit 21 the sign); a joint
            # encoder's 3 bytes may follow (unused). pr.decode_position would decode those too: 2-5 us a tick more
            counts = _decode_22bit(data)
            # btclient drops readings that jump more than 1/4 motor revolution in one cycle (§4). Two readings
            # in a row that agree with each other are believed, so a fast (or slow-loop) motion cannot latch it.
            if p.counts is not None and abs(counts - p.counts) > p.cts / 4 and self.configured and self.last_now:
                if p.jump_candidate is None or abs(counts - p.jump_candidate) > p.cts / 4:
                    p.jump_candidate = counts
                    p.corrupt += 1
                    return
            if p.jump_candidate is not None:
                self._rebase = True          # do not differentiate across the jump
            p.jump_candidate = None
            self._got[p.node_id] = counts
            return
        arb = msg.arbitration_id
        if not 0 <= arb <= pr.MAX_STD_ID:    # pr.parse_id's ProtocolError
            self.unexpected += 1
            return
        if (arb & (pr.GROUP_FLAG | pr.TO_MASK)) == (pr.GROUP_FLAG | pr.GROUP_PROPERTY):   # to group 6 (§1.5)
            src = (arb & pr.FROM_MASK) >> pr.NODE_ID_WIDTH
            try:
                prop, value = pr.decode_property_value(msg.data)
            except ProtocolError:
                self.unexpected += 1
                return
            if src == self.safety.node_id and self.safety.table and prop == self.safety.table.get("MODE"):
                self.safety_mode = value
            elif src == self.cfg.puck_ids[0] and self.pucks[src].table and \
                    prop == self.pucks[src].table.get("MODE"):
                self.puck_mode = value
        else:
            self.unexpected += 1

    def _update_measurement(self, now: float, first: bool = False) -> bool:
        """Fold this tick's replies into q and v; returns True when every puck answered."""
        got = self._got
        complete = len(got) == len(self.pucks)
        counts, worst = [], 0
        for i, p in self.pucks.items():
            c = got.get(i)
            if c is not None:
                p.counts = c
                p.missed = 0
            else:
                p.missed += 1
                p.missed_total += 1
                if p.missed > worst:
                    worst = p.missed
            counts.append(p.counts)
        self._max_missed = worst
        if None in counts:
            return False
        q = self.tr.counts_to_joint_list(counts)
        if first or self.last_now is None:
            self.v = np.zeros(arm.DOF)
        elif self._rebase:
            self._rebase = False
        else:
            dt = now - self.last_now
            if dt > 0:
                # first-order low-pass on the finite difference (libbarrett: ω_p = 180 rad/s):
                # v += alpha·((q - q_prev)/dt - v)
                alpha = 1.0 - math.exp(-self.cfg.velocity_filter_omega * dt)
                self.v = np.array([v + alpha * ((qn - qo) / dt - v)
                                   for qn, qo, v in zip(q, self.q.tolist(), self.v.tolist())])
        self.q = np.array(q)
        self.last_now = now
        return complete
