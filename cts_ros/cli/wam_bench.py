"""wam_bench: the WAM driver core's cost per tick with its simulated arm, its achieved rate, and the bus load.

    wam_bench [--rate 500] [--duration 5] [--rounds 2] [--loop-priority 0] [--json]

Two ways to run the driver against a simulated WAM, measured in turn in one process (``--rounds`` times each,
``--duration`` s per turn, ticking at ``--rate`` on absolute deadlines, holding the arm after Shift+Activate):

* ``sim``: what simulate mode is now, the simulated WAM as a python-can backend (``can_interface: sim``,
  :class:`cts_ros.wam.bus.SimBus`) on simulated time: each send hands the frame to the simulated pucks, each
  receive returns the replies that are due.
* ``virtual`` (the baseline, simulate mode before the sim backend): python-can's ``virtual`` bus, which copies
  every frame, with :class:`cts_ros.wam.sim.FakeWam` answering inside the driver's sends (a wrapper pumps it
  after each burst, as the driver's old ``after_send`` hook did), on the wall clock.

Reported per path: the CPU time of the ticking thread per tick, driver and simulation together (the mean over
each turn, from one CPU-clock reading per turn; median and p99 over the ticks the driver samples, one in eight),
the achieved tick rate, the bits on the wire per tick counted from the frames sent both ways (47 + 8·DLC bits
per standard frame, bit stuffing not counted; fact sheet §9) against the 1 Mbit/s bus; and the ratios
sim / virtual of the means, medians and p99s. For reference, one more turn of the same pacing loop with nothing
in the tick gives the loop's own CPU per tick (its sleep and wake-up, part of both means), and the means' ratio
without it. ``--loop-priority N`` runs the ticking thread SCHED_FIFO at N (as libbarrett's
loop on a real arm); 0, the default, is normal scheduling, as a simulation runs.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

from ..core.model import load_robot
from ..rt import DeadlineLoop, set_fifo
from ..wam import protocol as pr
from ..wam.bus import SimBus, open_bus
from ..wam.config import DriverConfig
from ..wam.driver import WamDriver
from ..wam.pid import MAX_LATE_PERIODS
from ..wam.sim import FakeWam, SimWam
from ..wam.simtime import SimClock

PATHS = ("virtual", "sim")


class _PumpedBus:
    """The baseline's wiring: a virtual bus whose sends are followed by the in-process fake's pump (after the
    request burst and after the second torque frame), so the pucks answer inside the driver's sends."""

    def __init__(self, bus, fake: FakeWam) -> None:
        self._bus, self._fake = bus, fake

    def send(self, msg, timeout=None) -> None:
        self._bus.send(msg, timeout=timeout)
        if not (len(msg.data) == 8 and pr.parse_id(msg.arbitration_id).dst == pr.GROUP_LOWER_WAM):
            self._fake.pump()

    def recv(self, timeout=None):
        return self._bus.recv(timeout=timeout)

    def shutdown(self) -> None:
        self._bus.shutdown()


class _Rig:
    def __init__(self, path: str, model, rate: float) -> None:
        self.path = path
        self.sim = SimWam(model)
        cfg = DriverConfig(rate_hz=rate)
        if path == "sim":
            self.clock = SimClock(real_time=False)     # the bench paces the ticks itself
            self.bus = SimBus(f"wam_bench_{os.getpid()}", sim=self.sim, clock=self.clock.now)
            self.drv = WamDriver(self.bus, cfg, model=model, clock=self.clock.now, sleep=self.clock.sleep)
            self._close = [self.bus]
        else:
            chan = f"wam_bench_{os.getpid()}_{id(self)}"
            self.clock = None
            fake = FakeWam(open_bus("virtual", chan), self.sim, max_catchup=MAX_LATE_PERIODS / rate)
            fake.pump = lambda f=fake: _pump(f)
            host = open_bus("virtual", chan)
            self.bus = _PumpedBus(host, fake)
            self.drv = WamDriver(self.bus, cfg, model=model)
            self._close = [host, fake.bus]
        self.drv.configure()
        self.sim.activate()  # the simulated pendant's Shift+Activate
        self.drv.start(self.now())

    def now(self) -> float:
        return self.clock.now() if self.clock is not None else time.monotonic()

    def tick(self) -> None:
        if self.clock is None:
            self.drv.tick()
        else:
            self.drv.tick(self.clock.now())
            self.clock.advance(self.drv.cfg.period)

    def close(self) -> None:
        self.drv.stop()
        for b in self._close:
            b.shutdown()


def _pump(fake: FakeWam) -> None:
    """FakeWam's old in-process pump: answer what is on the bus at wall-clock time (mapped onto the simulation),
    integrating at most max_catchup of backlog."""
    base = getattr(fake, "_pump_base", None)
    if base is None:
        base = fake._pump_base = (time.monotonic(), fake.sim.t)
    now = base[1] + (time.monotonic() - base[0])
    if now - fake.sim.t > fake.max_catchup:
        fake.sim.skip_to(now - fake.max_catchup)
    fake.poll(now)


def _turn(rig: _Rig, rate: float, duration: float) -> tuple[float, list[float], list[float], int]:
    """One turn: (mean CPU s per tick over the turn, the driver's sampled per-tick CPU times, stamps, bits)."""
    n0 = len(rig.sim.received)
    k0 = len(rig.drv.tick_times)
    stamps = []
    # never drops a deadline: every turn runs the same number of ticks
    loop = DeadlineLoop(1.0 / rate, clock=time.perf_counter, catch_up=math.inf)
    t_end = loop.deadline + duration
    c0 = time.thread_time()     # one reading per turn: a thread's CPU clock is a system call, ~30 us on some VMs
    while loop.deadline < t_end:
        loop.wait()
        rig.tick()
        stamps.append(time.perf_counter())
    cpu_mean = (time.thread_time() - c0) / max(1, len(stamps))
    frames = list(rig.sim.received)[n0:]
    host_bits = sum(pr.frame_bits(len(f.data)) for _, f in frames)
    return cpu_mean, list(rig.drv.tick_times[k0:]), stamps, host_bits


class _Idle:
    """No driver, no simulation: the pacing loop's own CPU per tick (its sleep, its wake-up), for reference."""

    def tick(self) -> None:
        pass


def _idle_turn(rate: float, duration: float) -> float:
    """One turn of the pacing loop with nothing in the tick: its CPU s per tick (the same loop as _turn's)."""
    rig = _Idle()
    loop = DeadlineLoop(1.0 / rate, clock=time.perf_counter, catch_up=math.inf)
    t_end = loop.deadline + duration
    n = 0
    stamps = []
    c0 = time.thread_time()
    while loop.deadline < t_end:
        loop.wait()
        rig.tick()
        stamps.append(time.perf_counter())
        n += 1
    return (time.thread_time() - c0) / max(1, n)


def bench(rate: float, duration: float, rounds: int = 2, loop_priority: int = 0) -> dict:
    """Both paths, ``rounds`` turns of ``duration`` s each, interleaved: the figures (the --json object)."""
    model = load_robot("wam7").model
    scheduling = "normal"
    if loop_priority > 0:
        why = set_fifo(loop_priority)
        scheduling = f"SCHED_FIFO {loop_priority}" if why is None else \
            f"normal (SCHED_FIFO {loop_priority} not applied: {why})"
    rigs = {p: _Rig(p, model, rate) for p in PATHS}
    acc = {p: {"cpu": [], "means": [], "ticks": 0, "wall": 0.0, "bits": 0} for p in PATHS}
    try:
        for rig in rigs.values():      # settle: activation, the first commands
            for _ in range(int(rate)):
                rig.tick()
        for _ in range(rounds):
            for p in PATHS:            # in turn, so both see the same machine
                mean, cpu, stamps, host_bits = _turn(rigs[p], rate, duration)
                a = acc[p]
                a["cpu"] += cpu
                a["means"].append(mean)
                a["ticks"] += len(stamps)
                a["wall"] += stamps[-1] - stamps[0] if len(stamps) > 1 else 0.0
                # replies: seven 3-byte position replies per tick, the status replies ignored (< 1 %)
                a["bits"] += host_bits + len(stamps) * 7 * pr.frame_bits(3)
        loop_cpu = _idle_turn(rate, duration)
    finally:
        for rig in rigs.values():
            rig.close()
        if scheduling.startswith("SCHED_FIFO"):
            set_fifo(0)
    out: dict = {"rate_hz": rate, "rounds": rounds, "duration_per_turn_s": duration, "scheduling": scheduling,
                 "load_average": list(os.getloadavg())}
    for p in PATHS:
        a = acc[p]
        c = np.array(a["cpu"]) * 1e6
        per_tick = a["bits"] / max(1, a["ticks"])
        out[p] = {"ticks": a["ticks"],
                  "achieved_rate_hz": (a["ticks"] - rounds) / a["wall"] if a["wall"] > 0 else float("nan"),
                  "tick_cpu_us": {"mean": float(np.mean(a["means"]) * 1e6), "median": float(np.median(c)),
                                  "p99": float(np.percentile(c, 99)), "max": float(c.max()), "samples": len(c)},
                  "bits_per_tick": per_tick, "bus_load": per_tick * rate / 1e6}
    out["ratio_sim_vs_virtual"] = {k: out["sim"]["tick_cpu_us"][k] / out["virtual"]["tick_cpu_us"][k]
                                   for k in ("mean", "median", "p99")}
    # for reference, not the target: the pacing loop's own CPU per tick (in both paths' means), and the means'
    # ratio without it (driver + simulation alone)
    out["loop_cpu_us"] = loop_cpu * 1e6
    v, s = out["virtual"]["tick_cpu_us"]["mean"], out["sim"]["tick_cpu_us"]["mean"]
    out["ratio_sim_vs_virtual_mean_net_of_loop"] = (s - out["loop_cpu_us"]) / (v - out["loop_cpu_us"]) \
        if v > out["loop_cpu_us"] else float("nan")
    out["targets"] = {"ratio_sim_vs_virtual_mean": 0.5}
    return out


def main(argv: list[str] | None = None) -> int:
    """``wam_bench``: exit status 0, or 2 on bad usage."""
    ap = argparse.ArgumentParser(prog="wam_bench", description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--duration", type=float, default=5.0, help="s per turn")
    ap.add_argument("--rounds", type=int, default=2, help="turns per path, interleaved")
    ap.add_argument("--loop-priority", type=int, default=0,
                    help="SCHED_FIFO priority of the ticking thread (1-99; 0, the default: normal scheduling)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if not (args.rate > 0 and args.duration > 0 and args.rounds > 0):
        print("wam_bench: error: --rate, --duration and --rounds must be > 0", file=sys.stderr)
        return 2
    if not 0 <= args.loop_priority <= 99:
        print("wam_bench: error: --loop-priority must be 0..99", file=sys.stderr)
        return 2
    r = bench(args.rate, args.duration, args.rounds, args.loop_priority)
    if args.json:
        print(json.dumps(r))
        return 0
    for p in PATHS:
        x, t = r[p], r[p]["tick_cpu_us"]
        print(f"{p:8s} driver + simulation CPU per tick  mean {t['mean']:6.1f} us  median {t['median']:6.1f} us  "
              f"p99 {t['p99']:6.1f} us  ({t['samples']} sampled); "
              f"{x['achieved_rate_hz']:6.1f} Hz of {r['rate_hz']:.0f}; "
              f"{x['bits_per_tick']:.0f} bits/tick, {100 * x['bus_load']:.1f} % of 1 Mbit/s")
    q = r["ratio_sim_vs_virtual"]
    print(f"sim / virtual: mean {q['mean']:.2f}, median {q['median']:.2f}, p99 {q['p99']:.2f}   (target <= 0.5)")
    print(f"pacing loop alone {r['loop_cpu_us']:.1f} us per tick (in both means); mean ratio without it "
          f"{r['ratio_sim_vs_virtual_mean_net_of_loop']:.2f}")
    print(f"load average {r['load_average'][0]:.1f}, scheduling {r['scheduling']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
