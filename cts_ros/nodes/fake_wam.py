"""``fake_wam``: a simulated Barrett WAM on a CAN bus (``ros2 run cts_ros fake_wam``). python-can only, no ROS.

Seven motor pucks and the safety module answer as the puck protocol says (cts_ros.wam.sim); the arm moves by
pinocchio ABA on the wam7 model plus joint friction. Typical use, on a SocketCAN bus:

    fake_wam --interface socketcan --channel vcan0 --activate-when-polled 1.0 [--tick-rate 500]

``--tick-rate HZ``: simulated time. Each position request advances the simulation by exactly 1/HZ s, so a reply
that is late in wall time is still on time in simulated time and a slow host changes nothing the arm does (the
driver runs with ``sim_time: true`` and publishes that time on /clock).

The pendant: ``--activate-after S`` presses Shift+Activate S seconds after start (negative: never);
``--activate-when-polled S`` presses it once a host (the driver's control loop, once active) has sent torque frames
without a gap for S seconds (simulated seconds with ``--tick-rate``), as the person at the arm does once the
driver is active (pressed before that, the driver idles the pucks again: it does not control them yet); at run time
SIGUSR1 = Shift+Activate, SIGUSR2 = Shift+Idle, or, with ``--stdin``, the lines ``activate``, ``idle``,
``estop``, ``reset N``, ``silent N…``, ``corrupt N`` (the next N motor-puck replies corrupted: a position reply
cut to 2 bytes, a property reply with byte 1 ≠ 0), ``quit``. Fault injection: ``--drop``, ``--delay``,
``--silent``, ``--corrupt N`` (the first N motor-puck replies; start-up retries a property read 3 times).
It refuses to start (exit 2, one line) on a bus where anything already answers as a puck or the safety module: it
listens, then asks a STAT get, before it answers anything. Every received frame that breaks the protocol is
logged; ``--report FILE`` writes a JSON summary (violations,
frame counts by ID and size, safety state) at exit. Never uses python-can's UDP multicast.
"""
from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time
from collections import Counter
from typing import Optional

from ..wam import protocol as pr
from ..wam import sim as wamsim
from ..wam.bus import open_bus


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="fake_wam", description=__doc__.split("\n\n")[0])
    ap.add_argument("--interface", default="socketcan", choices=["socketcan", "virtual"])
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--robot", default="wam7", help="robot name or URDF path for the dynamics")
    ap.add_argument("--vers", type=int, default=175, help="motor puck firmware VERS")
    ap.add_argument("--safety-vers", type=int, default=200)
    ap.add_argument("--joint-encoders", action="store_true", help="J1-J4 report 6-byte positions")
    ap.add_argument("--activate-after", type=float, default=-1.0, help="simulated Shift+Activate after S s")
    ap.add_argument("--activate-when-polled", type=float, default=-1.0,
                    help="simulated Shift+Activate once the host's torque frames have kept coming for S s")
    ap.add_argument("--tick-rate", type=float, default=0.0, metavar="HZ",
                    help="simulated time: each position request of the host advances the simulation by 1/HZ s, "
                         "however late it arrives in wall time (the host's loop at HZ, wam_driver sim_time: true); "
                         "0: the simulation follows the wall clock")
    ap.add_argument("--heartbeat-timeout", type=float, default=0.100)
    ap.add_argument("--velocity-escalation", type=float, default=0.5)
    ap.add_argument("--boot-time", type=float, default=0.3)
    ap.add_argument("--sim-dt", type=float, default=0.0005, help="dynamics step [s]; larger on slow hosts")
    ap.add_argument("--max-catchup", type=float, default=0.05,
                    help="most simulated time integrated at once when the host falls behind [s]")
    ap.add_argument("--idle-wait", type=float, default=0.0005,
                    help="longest wait for a frame before the dynamics are integrated again [s]; larger on slow hosts "
                         "(a frame is still answered as soon as it arrives)")
    ap.add_argument("--unzeroed", action="store_true", help="safety ZERO = 0 at start")
    ap.add_argument("--drop", type=float, default=0.0, help="fraction of puck replies lost")
    ap.add_argument("--delay", type=float, default=0.0, help="extra reply latency [s]")
    ap.add_argument("--silent", type=int, nargs="*", default=[], help="puck IDs that never answer")
    ap.add_argument("--corrupt", type=int, default=0, metavar="N",
                    help="the first N motor-puck replies are sent corrupted (stdin: 'corrupt N' at run time)")
    ap.add_argument("--duration", type=float, default=0.0, help="exit after S s (0: run until signalled)")
    ap.add_argument("--report", default="", help="write a JSON summary here at exit")
    ap.add_argument("--stdin", action="store_true", help="read pendant/fault commands from stdin")
    ap.add_argument("-v", "--verbose", action="store_true")
    return ap


def bus_taken(bus, listen: float = 0.5, clock=time.monotonic) -> Optional[str]:
    """Why this bus already has a WAM on it (a real arm, or another simulator), or None. Listens first, then asks
    a harmless question (a STAT get to pucks 1-7 and the safety module, §3.1) and listens again: any frame sent
    *from* one of those node IDs means something else answers as them. A simulator must never answer on the
    same IDs as a real arm's pucks."""
    from ..wam.properties import PuckType, table_for

    def heard(until: float) -> Optional[int]:
        while True:
            left = until - clock()
            if left <= 0:
                return None
            msg = bus.recv(timeout=left)
            if msg is None:
                return None
            if msg.is_error_frame or msg.is_extended_id:
                continue
            src = pr.parse_id(msg.arbitration_id).src
            if 1 <= src <= 7 or src == pr.SAFETY_ID:
                return src

    src = heard(clock() + listen)
    if src is None:
        stat = table_for(PuckType.UNKNOWN).number("STAT")
        for node in (*range(1, 8), pr.SAFETY_ID):
            bus.send(pr.to_message(pr.get_request(node, stat)))
        src = heard(clock() + listen)
    if src is None:
        return None
    what = "the safety module" if src == pr.SAFETY_ID else f"puck {src}"
    return f"{what} already answers on this bus (a real arm, or another simulator): a simulated WAM must not"


def report(fake: wamsim.FakeWam) -> dict:
    sim = fake.sim
    with sim.lock:
        frames = list(sim.received)
        by_id = Counter(f"{f.arbitration_id:03X}/{len(f.data)}" for _, f in frames)
        return {
            "violations": [str(v) for v in sim.violations],
            "frames_received": len(frames),
            "frames_by_id_dlc": dict(by_id),
            "position_requests": sim.position_requests,
            "torque_frames": sim.torque_frames,
            "frames_sent": fake.sent,
            "safety_mode": pr.SAFETY_MODE_NAMES[sim.safety.mode],
            "pen": wamsim.decode_pen(sim.safety.pen()),
            "estops": sim.estop_count,
            "corrupted_replies": sim.faults.corrupted,
            "q": sim.q.tolist(),
            "puck_modes": [p.props["MODE"] for p in sim.pucks.values()],
        }


def _command(fake: wamsim.FakeWam, line: str, stop: threading.Event, log: logging.Logger) -> None:
    words = line.split()
    if not words:
        return
    sim = fake.sim
    cmd = words[0].lower()
    try:
        _run_command(sim, cmd, words, stop, log)
    except ValueError:                   # e.g. "reset x": a typo must not end the reader
        log.warning("bad command %r", line)


def _run_command(sim: wamsim.SimWam, cmd: str, words: list, stop: threading.Event, log: logging.Logger) -> None:
    if cmd == "activate":
        log.info("Shift+Activate: %s", "ok" if sim.activate() else "refused")
    elif cmd == "idle":
        sim.idle()
        log.info("Shift+Idle")
    elif cmd == "estop":
        sim.estop()
        log.info("E-STOP")
    elif cmd == "reset" and len(words) == 2:
        sim.reset_puck(int(words[1]))
    elif cmd == "silent":
        sim.faults.silent = {int(w) for w in words[1:]}
    elif cmd == "corrupt" and len(words) == 2:
        n = int(words[1])
        if n < 0:
            raise ValueError(n)
        with sim.lock:                   # the replies are built under the same lock
            sim.faults.corrupt_next = n
        log.info("the next %d motor-puck replies will be corrupted", n)
    elif cmd in ("quit", "exit"):
        stop.set()
    else:
        log.warning("unknown command %r", " ".join(words))


def _build_sim(args: argparse.Namespace) -> wamsim.SimWam:
    """The simulated arm the command line describes."""
    from ..core.model import load_robot

    model = load_robot(args.robot).model
    safety = wamsim.SafetySpec(vers=args.safety_vers, heartbeat_timeout=args.heartbeat_timeout,
                               velocity_escalation=args.velocity_escalation, zero=0 if args.unzeroed else 1)
    faults = wamsim.FaultInjection(drop_fraction=args.drop, delay=args.delay, silent=set(args.silent),
                                   corrupt_next=args.corrupt)
    return wamsim.SimWam(model, pucks=wamsim.default_pucks(vers=args.vers, joint_encoders=args.joint_encoders),
                         safety=safety, params=wamsim.SimParams(boot_time=args.boot_time, sim_dt=args.sim_dt),
                         faults=faults)


def _open_free_bus(args: argparse.Namespace):
    """The bus, or None (said why on stderr) when it cannot be opened or something answers as the WAM already."""
    try:
        bus = open_bus(args.interface, args.channel)
    except Exception as e:  # noqa: BLE001 - e.g. no such CAN device
        print(f"fake_wam: cannot open {args.interface}:{args.channel}: {e}", file=sys.stderr, flush=True)
        return None
    try:
        why = bus_taken(bus)
    except Exception as e:  # noqa: BLE001 - a bus that fails the question is no place to simulate on either
        why = f"cannot ask the bus who is on it: {e}"
    if why:
        print(f"fake_wam: refusing to start on {args.interface}:{args.channel}: {why}", file=sys.stderr, flush=True)
        bus.shutdown()
        return None
    return bus


def _pendant(args: argparse.Namespace, sim: wamsim.SimWam, sim_now, stop: threading.Event,
             log: logging.Logger) -> None:
    """Until stopped (or ``--duration``): the simulated person at the arm (``--activate-after``,
    ``--activate-when-polled``), and every new protocol violation logged."""
    t0 = time.monotonic()
    s0 = sim_now()
    activated = args.activate_after < 0
    on_poll = args.activate_when_polled >= 0
    polled_since = last_poll = None
    n_req = 0
    n_viol = 0
    while not stop.is_set():
        stop.wait(0.05)
        now = sim_now()
        el = time.monotonic() - t0
        if not activated and now - s0 >= args.activate_after:
            activated = True
            log.info("simulated pendant: Shift+Activate %s", "ok" if sim.activate() else "refused")
        if on_poll:
            # the driver's loop runs from its configure (position requests: the heartbeat); it controls once it is
            # active, when the torque frames come: the person at the arm presses Shift+Activate then
            n = sim.torque_frames
            if n > n_req:
                n_req, last_poll = n, now
                polled_since = now if polled_since is None else polled_since
            elif last_poll is not None and now - last_poll > max(0.5, 2 * args.heartbeat_timeout):
                polled_since = None  # a gap: the host is not (yet) running its loop
            if polled_since is not None and now - polled_since >= args.activate_when_polled:
                on_poll = False
                log.info("simulated pendant: Shift+Activate (the host's loop for %.1f s) %s",
                         now - polled_since, "ok" if sim.activate() else "refused")
        if len(sim.violations) > n_viol:
            for v in sim.violations[n_viol:]:
                log.warning("protocol violation: %s", v)
            n_viol = len(sim.violations)
        if args.duration > 0 and el >= args.duration:
            break


def main(argv: Optional[list[str]] = None, stdin=None) -> int:
    """``stdin``: where ``--stdin`` reads its commands (default sys.stdin)."""
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    if args.corrupt < 0:
        print("fake_wam: --corrupt needs N >= 0", file=sys.stderr, flush=True)
        return 2
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="[fake_wam] %(levelname)s %(message)s")
    log = logging.getLogger("fake_wam")
    sim = _build_sim(args)
    bus = _open_free_bus(args)
    if bus is None:
        return 2
    if args.tick_rate < 0:
        print("fake_wam: --tick-rate needs HZ >= 0", file=sys.stderr, flush=True)
        return 2
    fake = wamsim.FakeWam(bus, sim, max_catchup=args.max_catchup,
                          tick_period=1.0 / args.tick_rate if args.tick_rate > 0 else None)
    # the pendant's timing is in the simulation's time (with --tick-rate: the host's ticks)
    sim_now = (lambda: sim.t) if args.tick_rate > 0 else time.monotonic
    stop = threading.Event()
    in_main = threading.current_thread() is threading.main_thread()
    if in_main:
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        signal.signal(signal.SIGINT, lambda *_: stop.set())
        signal.signal(signal.SIGUSR1, lambda *_: log.info("Shift+Activate: %s", "ok" if sim.activate() else "refused"))
        signal.signal(signal.SIGUSR2, lambda *_: sim.idle())
    if args.stdin:
        source = sys.stdin if stdin is None else stdin

        def reader():
            for line in source:
                _command(fake, line, stop, log)
            # stdin closed: keep running until signalled
        threading.Thread(target=reader, daemon=True).start()
    fake.start(idle_wait=args.idle_wait)
    log.info("simulating a WAM on %s:%s (pucks VERS %d, safety VERS %d)", args.interface, args.channel,
             args.vers, args.safety_vers)
    print("fake_wam: ready", flush=True)
    try:
        _pendant(args, sim, sim_now, stop, log)
    finally:
        fake.stop()
        summary = report(fake)
        if args.report:
            with open(args.report, "w") as fh:
                json.dump(summary, fh, indent=1)
        bus.shutdown()
        log.info("stopped: %d frames received, %d violations", summary["frames_received"], len(summary["violations"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
