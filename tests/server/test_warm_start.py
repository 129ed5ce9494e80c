"""Once a process has warmed its kernels (``controller.jit.warm_up``, as the server, the loop's
process and the mock's do before the loop ticks), nothing compiles in a tick: a first call with a
new argument type would load or compile machine code for tens of milliseconds and overrun the
1 ms period (a read-only model array did, 24 ms at the first real-time tick)."""

import numpy as np

from controller import jit
from protocols import spec
from server.devices.clock import SimClock
from server.realtime.loop import LoopConfig, LoopCore, SetMode
from server.realtime.runners import SimRunner
from server.sim import MockDevice, Move, Plate


def _signatures():
    return {k.py_func.__qualname__: len(k.signatures) for k in jit.KERNELS}


def test_after_the_warm_up_no_tick_compiles_anything():
    jit.warm_up(("server.sim.mock", "server.realtime.safety", "server.realtime.loop", "server.storage.recording"))
    before = _signatures()
    clock = SimClock()
    dev = MockDevice("p01_mild", clock=clock)
    cfg = dev.cfg
    face = spec.peg_target(3, cfg.device_height_m, cfg.side)
    dev.plates.append(Plate(center=face[:3, 3].copy(), axis=-face[:3, 2]))
    runner = SimRunner(LoopCore(dev.arm, LoopConfig()), dev, clock)
    dev.perform([Move(spec.peg_target(3, cfg.device_height_m, cfg.side, 0.04)), Move(None)])
    for mode, params in (("gravity", {}), ("hold", {"stiffness": 0.5}), ("manual", {"gravity_support": 0.5})):
        runner.send(SetMode(mode, params))
        runner.run(0.4)
    dev.inject("nan_wrench", 1)  # a fault: the supervisor's slow path
    runner.run(0.01)
    rows, _, events = runner.drain()
    assert any(e["kind"] == "fault" for e in events) and np.any(rows[:, runner.core.layout.slices["enable"]])
    grown = {k: (before.get(k, 0), n) for k, n in _signatures().items() if n != before.get(k, 0)}
    assert not grown, f"kernels compiled after the warm-up (signatures before, after): {grown}"


def test_after_the_warm_up_no_two_arm_tick_compiles_anything():
    """The two-arm core (its arms' distance, the mirror mode on both roles, the finish per arm)."""
    from server.sim.bilateral import BilateralMock

    jit.warm_up(("server.sim.mock", "server.realtime.safety", "server.realtime.loop", "server.storage.recording"))
    before = _signatures()
    dev = BilateralMock("p01_mild")
    core = LoopCore(dev.arms, LoopConfig(affected_side=dev.affected_side))
    runner = SimRunner(core, dev, dev.clock)
    dev.perform([Move(spec.peg_target(1, dev.cfg.device_height_m, dev.unaffected_side)), Move(None)])
    for mode in ("gravity", "mirror"):
        runner.send(SetMode(mode))
        runner.run(1.0)
    dev.inject("nan_wrench", 1, arm="left")
    runner.run(0.01)
    rows, _, events = runner.drain()
    assert any(e["kind"] == "fault" for e in events) and np.any(rows[:, core.layout.slices["left.enable"]])
    grown = {k: (before.get(k, 0), n) for k, n in _signatures().items() if n != before.get(k, 0)}
    assert not grown, f"kernels compiled after the warm-up (signatures before, after): {grown}"
