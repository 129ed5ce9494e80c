"""CAN driver benchmark: the driver against the mock exposed as CAN nodes on python-can's virtual
bus (one process), lock-step at 500 Hz device time: each cycle waits for its 23 feedback frames.

    python bench/can_driver.py --cycles 5000 --json

Prints one JSON object: cycles, feedback frames (expected 23 per cycle), wall time and cycles per
second, the SYNC -> drive 1 TPDO1 round trip (p50/p99/max, us) and the driver's own CPU per
cycle (read + write, thread time). The wall pace is the emulated nodes' and the driver's Python
together; on a real bus the nodes answer in hardware and the driver's share is what the loop pays.
"""

from __future__ import annotations

import argparse
import json
import logging
import time

import numpy as np

from server.devices.clock import SimClock
from server.devices.can import DEFAULT_CHANNELS, DEFAULT_COUNTS_PER_RAD, DEFAULT_RATED_TORQUE_NM, CanDevice
from server.devices.can.emulator import EmulatedExo
from server.sim import MockDevice

FRAMES_PER_CYCLE = 7 * 2 + 4 * 2 + 1


def run(cycles: int) -> dict:
    logging.disable(logging.ERROR)
    ch = [dict(c, channel=c["channel"] + "-bench") for c in DEFAULT_CHANNELS]
    zero = np.array([1000, -2000, 3000, 400, -500, 600, 70000])
    emu = EmulatedExo(MockDevice(patient=None, clock=SimClock()), ch, 500.0, DEFAULT_COUNTS_PER_RAD,
                      DEFAULT_RATED_TORQUE_NM, zero)
    dev = CanDevice(channels=ch, rate_hz=500.0, home_offset_counts=(-zero).tolist())
    try:
        s = dev.read()
        f0, own, t0 = dev.feedback_frames, 0.0, time.perf_counter()
        for _ in range(cycles):
            c0 = time.thread_time()
            f = dev.feedback_frames
            dev.write(np.zeros(7))
            own += time.thread_time() - c0
            deadline = time.perf_counter() + 0.05
            while dev.feedback_frames - f < FRAMES_PER_CYCLE and time.perf_counter() < deadline:
                time.sleep(0.0002)
                dev._drain()
            c0 = time.thread_time()
            s = dev.read()
            own += time.thread_time() - c0
        wall = time.perf_counter() - t0
        return {"cycles": cycles, "feedback_frames": dev.feedback_frames - f0,
                "expected_frames": cycles * FRAMES_PER_CYCLE, "faults": dev.errors[:5], "seq": s.seq,
                "wall_s": wall, "cycles_per_s": cycles / wall, "round_trip_us": dev.latency_summary(),
                "driver_cpu_per_cycle_us": own / cycles * 1e6}
    finally:
        dev.close()
        emu.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cycles", type=int, default=5000)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    out = run(a.cycles)
    print(json.dumps(out) if a.json else json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
