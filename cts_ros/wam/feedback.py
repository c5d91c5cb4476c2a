"""The WAM driver's feedback: the pucks' replies decoded into joint positions and a filtered velocity. No ROS.

:class:`Feedback` is the part of :class:`~cts_ros.wam.driver.WamDriver` that the cycle calls for every received
frame (the per-frame fast path: a packed position reply, §4, is decoded by hand) and once per tick to fold the
replies into ``q`` and ``v`` (libbarrett's first-order low-pass on the finite difference, §4 / §8.5).
"""
from __future__ import annotations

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
            if self._late_window:
                # after the last deadline, before this request: the answer to the last request, late
                p.late += 1
                self._late[p.node_id] = counts
            elif p.node_id in self._got:
                p.late += 1                  # two in one window: the first answered the request before, late
                self._got[p.node_id] = counts
            else:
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

    def _take_late(self) -> None:
        """Take what arrived between the last tick's deadline and this tick's request (late replies, status)."""
        if self._prev_sample is None:
            return
        recv = self.bus.recv
        self._late_window = True
        try:
            while True:
                try:
                    msg = recv(timeout=0.0)
                except Exception:  # noqa: BLE001 - collect() reports a failing bus
                    break
                if msg is None:
                    break
                self._on_frame(msg)
        finally:
            self._late_window = False

    def _update_measurement(self, now: float, first: bool = False) -> bool:
        """Fold this tick's replies into q and v; returns True when every puck answered.

        Velocity is differentiated per puck, over the time between the two requests its counts answer (a late
        reply counts at its own request's time), then filtered as libbarrett does: a first-order low-pass by
        backward Euler, v += α·(raw - v) with α = ωT/(1 + ωT) and T the nominal period (LB
        first_order_filter-inl.h; 0.265 at 500 Hz, ω = 180 rad/s). A puck whose reply is missing keeps its last
        rate, and its count is moved on by that rate to now: the torque of a tick never uses a count more than one
        tick old unmoved (the driver's tick sends the last torque again instead, see WamDriver._end).
        """
        got, late, prev = self._got, self._late, self._prev_sample
        complete = len(got) == len(self.pucks)
        rebase = self._rebase or first or self.last_now is None
        self._rebase = False
        counts, worst = [], 0
        for i, p in self.pucks.items():
            c, t = got.get(i), now
            if c is None and i in late and prev is not None:
                c, t = late[i], prev             # the reply to the last request, late: as of that request
            if c is not None:
                if not rebase and p.counts is not None and p.t_counts is not None and t > p.t_counts:
                    p.rate = (c - p.counts) / (t - p.t_counts)
                p.counts, p.t_counts = c, t
            if i in got:
                p.missed = 0
            else:
                # no reply by the deadline; one that came late since makes the count one tick old, no older
                p.missed = 1 if i in late and prev is not None else p.missed + 1
                p.missed_total += 1
                if p.missed > worst:
                    worst = p.missed
            if p.counts is None:
                counts.append(None)
            elif p.t_counts is not None and p.t_counts < now and p.missed == 1:
                counts.append(p.counts + p.rate * (now - p.t_counts))   # one tick old: moved on by its rate
            else:
                counts.append(p.counts)
        late.clear()
        self._max_missed = worst
        self._prev_sample = now
        if None in counts:
            return False
        q = self.tr.counts_to_joint_list(counts)
        if rebase:
            self.v = np.zeros(arm.DOF) if first or self.last_now is None else self.v
            if first or self.last_now is None:
                for p in self.pucks.values():
                    p.rate = 0.0
        else:
            raw = self.tr.counts_to_joint_list([p.rate for p in self.pucks.values()])   # linear: p2jp · rate
            a = self._alpha()
            self.v = np.array([v + a * (r - v) for r, v in zip(raw, self.v.tolist())])
        self.q = np.array(q)
        self.last_now = now
        return complete

    def _alpha(self) -> float:
        """The filter's α = ωT/(1 + ωT) for the nominal period T (libbarrett's backward Euler)."""
        wt = self.cfg.velocity_filter_omega * self.cfg.period
        return wt / (1.0 + wt)
