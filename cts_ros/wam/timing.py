"""The control cycle's bus timing from the protocol (§1.1, §4, §9 of the WAM CAN fact sheet). No ROS, no bus.

The driver's reply deadline comes from here, not from the period: how long, on a healthy 1 Mbit/s bus, the position
request, one status read and its reply, and the seven position replies can take, each frame with its worst-case
stuff bits, plus the pucks' turnaround. A reply later than that is late (counted in diagnostics), whatever the
rate. The same numbers tell whether a rate leaves room for the cycle at all.
"""
from __future__ import annotations

from dataclasses import dataclass

from . import protocol as pr

BIT_RATE = 1_000_000          # §1.1: 1 Mbit/s
# §4: "the sample instant is about 75 µs after the puck gets the request" (OWD, Barrett's estimate); the manual's
# budget (§9) is likewise 75 µs per frame against 55-71 µs of bits: the pucks answer within that
PUCK_TURNAROUND = 75e-6
# the host's side, not the protocol's: SocketCAN's receive path and the loop thread's wake-up (§9 "+ PC time")
DEFAULT_REPLY_MARGIN = 250e-6


def frame_time(dlc: int, worst_case: bool = True, bit_rate: float = BIT_RATE) -> float:
    """Seconds one standard data frame takes on the wire (§9: 47 + 8·DLC bits, + stuff bits in the worst case).

    Args:
        dlc: the data length.
        worst_case: with the most stuff bits the frame can have.
        bit_rate: bits per second.

    Returns:
        The frame's time [s].
    """
    return pr.frame_bits(dlc, worst_case) / bit_rate


@dataclass(frozen=True)
class CycleTiming:
    """One control cycle's bus time [s], in the order the frames go out (§9)."""

    request: float        # the position request (DLC 1)
    turnaround: float     # the pucks' answer starts this long after the request
    status: float         # one status get (DLC 1) and its reply (DLC 6), in the same window
    replies: float        # the position replies, back to back
    torques: float        # the two packed torque frames (DLC 8)

    @property
    def reply_window(self) -> float:
        """From the request going out to the last position reply being in [s]."""
        return self.request + self.turnaround + self.status + self.replies

    @property
    def cycle(self) -> float:
        """The whole cycle's bus time [s]: the reply window and the torques."""
        return self.reply_window + self.torques


def cycle_timing(n_pucks: int = 7, position_dlc: int = 3, worst_case: bool = True,
                 bit_rate: float = BIT_RATE, turnaround: float = PUCK_TURNAROUND) -> CycleTiming:
    """The bus time of one cycle of the driver (§9; the status read is the driver's, every few ticks).

    Args:
        n_pucks: position replies per cycle.
        position_dlc: 3, or 6 when a puck reports a joint encoder too (§4).
        worst_case: every frame with its most stuff bits.
        bit_rate: bits per second.
        turnaround: the pucks' response time after the request [s].

    Returns:
        The timing.
    """
    ft = lambda dlc: frame_time(dlc, worst_case, bit_rate)   # noqa: E731
    return CycleTiming(request=ft(1), turnaround=turnaround, status=ft(1) + ft(6),
                       replies=n_pucks * ft(position_dlc), torques=2 * ft(8))


def reply_deadline(period: float, position_dlc: int = 3, margin: float = DEFAULT_REPLY_MARGIN,
                   n_pucks: int = 7) -> tuple[float, str]:
    """How long a tick waits for the position replies after its request: the worst-case reply window (§9) plus
    the host's ``margin``, but never so long that the torques could not go out within the period.

    Args:
        period: the control period [s].
        position_dlc: the position replies' DLC (6 with joint encoders).
        margin: the host's receive-path allowance [s].
        n_pucks: the number of position replies.

    Returns:
        ``(deadline [s], warning)``; the warning is "" when the worst-case cycle fits in the period, else one line
        saying that it does not (replies may then come late at this rate).
    """
    t = cycle_timing(n_pucks, position_dlc)
    want = t.reply_window + margin
    room = period - t.torques
    if want <= room:
        return want, ""
    return max(room, 0.1 * period), (
        f"at {1.0 / period:g} Hz the cycle's frames take up to {t.cycle * 1e3:.2f} ms on the bus and the reply "
        f"window {t.reply_window * 1e3:.2f} ms: the period {period * 1e3:.2f} ms leaves no margin, replies may "
        f"come late (§9)")
