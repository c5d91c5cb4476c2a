"""wam_bench: the WAM driver core's cost per tick, its achieved rate, and the CAN bus load it generates.

    wam_bench [--rate 500] [--duration 10] [--loop-priority 50] [--json]

The driver core runs against the simulated pucks on a python-can ``virtual`` bus (as ``simulate: true`` does:
the pucks answer inside the driver's sends), at ``--rate`` on absolute deadlines, holding the arm after
Shift+Activate. Reported: the driver's own thread CPU time per tick (median, p99; the simulated pucks' CPU time,
spent inside the driver's sends, is measured and subtracted), the achieved tick rate, and the bits on the wire per tick counted from the frames actually sent both ways
(47 + 8·DLC bits per standard frame, bit stuffing not counted; fact sheet §9), against the 1 Mbit/s bus.

``--loop-priority N`` (N > 0) runs the benchmark's thread, which ticks the driver, SCHED_FIFO at priority N, as
libbarrett runs its control loop (priority 50, fact sheet §8.4), the default: that is how a driver of a real arm
runs (README, "Driving a real WAM"); 0 is normal scheduling. Where SCHED_FIFO is not permitted the benchmark runs
on normal scheduling and says so. On a shared
machine a tick that other processes preempt comes back to cold caches and costs more CPU time, which is most of
the p99 there; the real-time figure shows the tick without that.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from .core.model import load_robot
from .wam import protocol as pr
from .wam.driver import DriverConfig, WamDriver
from .wam.pucks import FakeWam, SimWam, open_bus


def bench(rate: float, duration: float, loop_priority: int = 0) -> dict:
    model = load_robot("wam7").model
    chan = f"wam_bench_{os.getpid()}"
    fake = FakeWam(open_bus("virtual", chan), SimWam(model), max_catchup=1.2 / rate)
    bits = {"host": 0, "pucks": 0}
    sending = fake.bus.send

    def counted_send(msg, *a, **kw):  # frames the pucks put on the wire
        bits["pucks"] += pr.frame_bits(len(msg.data))
        return sending(msg, *a, **kw)

    fake.bus.send = counted_send
    fake.attach_clock()
    sim_cpu = [0.0]

    def timed_pump() -> None:  # the simulation runs inside the driver's sends: keep its CPU time apart
        c0 = time.thread_time()
        fake.pump()
        sim_cpu[0] += time.thread_time() - c0

    bus = open_bus("virtual", chan)
    drv = WamDriver(bus, DriverConfig(rate_hz=rate), model=model, after_send=timed_pump)
    scheduling = "normal"
    try:
        if loop_priority > 0:
            try:  # Linux: pid 0 is the calling thread
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(loop_priority))
                scheduling = f"SCHED_FIFO {loop_priority}"
            except (AttributeError, OSError) as e:
                scheduling = f"normal (SCHED_FIFO {loop_priority} not applied: {e})"
        drv.configure()
        fake.sim.activate()  # the simulated pendant's Shift+Activate
        drv.start()
        for _ in range(int(rate)):  # one second to settle (activation, first commands)
            drv.tick()
        n_host0 = len(fake.sim.received)
        bits["pucks"] = 0
        cpu, stamps = [], []
        period = 1.0 / rate
        t_next = time.perf_counter()
        t_end = t_next + duration
        while t_next < t_end:
            c0, s0 = time.thread_time(), sim_cpu[0]
            drv.tick()
            cpu.append(time.thread_time() - c0 - (sim_cpu[0] - s0))
            stamps.append(time.perf_counter())
            t_next += period
            delay = t_next - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        host_frames = list(fake.sim.received)[n_host0:]
        bits["host"] = sum(pr.frame_bits(len(f.data)) for _, f in host_frames)
        drv.stop()
    finally:
        if scheduling.startswith("SCHED_FIFO"):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        bus.shutdown()
        fake.bus.shutdown()
    ticks = len(stamps)
    wall = stamps[-1] - stamps[0] if ticks > 1 else float("nan")
    per_tick = (bits["host"] + bits["pucks"]) / max(1, ticks)
    c = np.array(cpu) * 1e6
    return {
        "rate_hz": rate,
        "ticks": ticks,
        "achieved_rate_hz": (ticks - 1) / wall,
        "tick_cpu_us": {"median": float(np.median(c)), "p99": float(np.percentile(c, 99)), "max": float(c.max())},
        "bits_per_tick": per_tick,
        "bus_load": per_tick * rate / 1e6,
        "bus_load_at_achieved_rate": per_tick * ((ticks - 1) / wall) / 1e6,
        "host_frames_per_tick": len(host_frames) / max(1, ticks),
        "load_average": list(os.getloadavg()),
        "scheduling": scheduling,
        "targets": {"tick_cpu_us_p99": 300},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="wam_bench", description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--loop-priority", type=int, default=50,
                    help="SCHED_FIFO priority of the ticking thread (1-99, default 50 as libbarrett; 0: normal)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if not (args.rate > 0 and args.duration > 0):
        print("wam_bench: error: --rate and --duration must be > 0", file=sys.stderr)
        return 2
    if not 0 <= args.loop_priority <= 99:
        print("wam_bench: error: --loop-priority must be 0..99", file=sys.stderr)
        return 2
    r = bench(args.rate, args.duration, args.loop_priority)
    if args.json:
        print(json.dumps(r))
        return 0
    t = r["tick_cpu_us"]
    print(f"driver tick CPU  median {t['median']:6.1f} us  p99 {t['p99']:6.1f} us  max {t['max']:6.1f} us"
          "   (target p99 <= 300 us)")
    print(f"achieved rate    {r['achieved_rate_hz']:6.1f} Hz of {r['rate_hz']:.0f} Hz ({r['ticks']} ticks)")
    print(f"bus              {r['bits_per_tick']:.0f} bits/tick, {r['host_frames_per_tick']:.2f} host frames/tick, "
          f"load {100 * r['bus_load']:.1f} % of 1 Mbit/s at {r['rate_hz']:.0f} Hz")
    print(f"load average {r['load_average'][0]:.1f}, scheduling {r['scheduling']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
