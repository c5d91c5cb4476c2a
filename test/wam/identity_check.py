"""Identity check (a script, not a test): the same command stream through the driver and the simulated WAM, every
tick's state recorded exactly, saved from one checkout and compared bit for bit in another.

    PYTHONPATH=<checkout A> python test/wam/identity_check.py save /tmp/ref.pkl
    PYTHONPATH=<checkout B> python test/wam/identity_check.py compare /tmp/ref.pkl    # exit 0: IDENTICAL

Two runs of 4000 ticks at 500 Hz each: 'sim' (the SimBus backend on a SimClock, as wam_bench's sim path and the
driver tests) and 'virtual' (a virtual bus with FakeWam polled after every send, on the same simulated clock: the
baseline's shared code, deterministically). 300 ticks idle (the pucks brake), then Shift+Activate and a sinusoidal
target on all seven joints (J2 rests on its mechanical stop). Compared: each tick's simulated and measured q and v,
the effort sent, fresh / sent / fault, every host frame (time, ID, bytes), the protocol violations, the frames sent.
"""
import hashlib
import os
import pickle
import sys

import numpy as np
from cts_ros.core.model import load_robot
from cts_ros.wam.bus import SimBus, open_bus
from cts_ros.wam.config import DriverConfig
from cts_ros.wam.driver import WamDriver
from cts_ros.wam.sim import FakeWam, SimWam
from cts_ros.wam.simtime import SimClock

N = 4000
RATE = 500.0


class Pumped:
    """The host's side of a virtual bus whose fake answers inside each send, at the simulated clock's time."""

    def __init__(self, bus, fake: FakeWam, clock: SimClock) -> None:
        self._bus, self._fake, self._clock = bus, fake, clock

    def send(self, msg, timeout=None) -> None:
        self._bus.send(msg, timeout=timeout)
        self._fake.poll(self._clock.now())

    def recv(self, timeout=None):
        return self._bus.recv(timeout=0.0)

    def shutdown(self) -> None:
        self._bus.shutdown()


def command(t: float, q0: np.ndarray) -> np.ndarray:
    """A smooth swing on every joint, J4 kept within its 3.1 limit."""
    w = np.array([0.5, 0.3, 0.7, 0.4, 1.1, 0.9, 1.3])
    a = np.array([0.4, 0.3, 0.5, 0.5, 0.8, 0.6, 1.0])
    q = q0 + a * np.sin(w * t) * min(1.0, t / 2.0)
    q[3] = min(q[3], 3.1)
    return q


def run(kind: str) -> dict:
    """One run ('sim' or 'virtual'): everything recorded, as plain values."""
    model = load_robot("wam7").model
    sim = SimWam(model)
    clock = SimClock(real_time=False)
    cfg = DriverConfig(rate_hz=RATE)
    if kind == "sim":
        bus = SimBus(f"id_{os.getpid()}", sim=sim, clock=clock.now)
        close = [bus]
    else:
        ch = f"idv_{os.getpid()}"
        fake = FakeWam(open_bus("virtual", ch), sim)
        bus = Pumped(open_bus("virtual", ch), fake, clock)
        close = [bus, fake.bus]
    drv = WamDriver(bus, cfg, model=model, clock=clock.now, sleep=clock.sleep)
    drv.configure()
    drv.start(clock.now())
    rec, q0, t0, accepted = [], None, 0.0, 0
    for k in range(N):
        t = clock.now()
        if k == 300:
            sim.activate()   # idle (braking) first, then Shift+Activate
        if drv.active:
            if q0 is None:
                q0, t0 = drv.q.copy(), t
            accepted += drv.set_command(command(t - t0, q0), t)[0]
        r = drv.tick(t)
        clock.advance(cfg.period)
        rec.append((t, sim.t, sim.q.tobytes(), sim.v.tobytes(), drv.q.tobytes(), drv.v.tobytes(),
                    r.effort.tobytes(), r.fresh, r.sent_torque, drv.fault))
    frames = [(t, f.arbitration_id, bytes(f.data)) for t, f in sim.received]
    for b in close:
        b.shutdown()
    return {"ticks": rec, "frames": frames, "violations": [str(v) for v in sim.violations], "fault": drv.fault,
            "sent": drv.frames_sent, "q_final": sim.q.tolist(), "accepted": accepted}


def digest(r: dict) -> str:
    return hashlib.sha256(pickle.dumps(r)).hexdigest()[:16]


def main() -> int:
    mode, path = sys.argv[1], sys.argv[2]
    res = {k: run(k) for k in ("sim", "virtual")}
    for k, r in res.items():
        print(k, "ticks", len(r["ticks"]), "frames", len(r["frames"]), "fault", r["fault"], "violations",
              len(r["violations"]), "accepted", r["accepted"], "q_final", np.round(r["q_final"], 4).tolist(),
              "digest", digest(r))
    if mode == "save":
        with open(path, "wb") as f:
            pickle.dump(res, f)
        return 0
    with open(path, "rb") as f:
        ref = pickle.load(f)
    same = True
    for k in res:
        for key in ref[k]:
            if ref[k][key] != res[k][key]:
                same = False
                if key == "ticks":
                    i = next(i for i, (x, y) in enumerate(zip(ref[k][key], res[k][key])) if x != y)
                    print(k, "ticks differ first at tick", i)
                else:
                    print(k, key, "differs")
    print("IDENTICAL" if same else "DIFFERENT")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
