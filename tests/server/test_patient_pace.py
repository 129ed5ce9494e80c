"""The virtual patient's pace (server.sim.patient): an effort-paced patient slows its reach where
the device makes it push harder than its comfortable force, and keeps its plan where it does
not; a plan-paced one keeps its plan whatever the device asks. So completion time can tell
controllers apart on the first kind, and by construction cannot on the second."""

from dataclasses import replace

import pytest

from protocols import spec
from server.devices.clock import SimClock
from server.realtime.loop import LoopConfig, LoopCore, SetMode
from server.realtime.runners import SimRunner
from server.sim import MockDevice, Move


def _reach(mode: str, patient: str, comfortable_n: float | None = None) -> dict:
    """One reach to chapter 4's target 1 and back in ``mode``: the planned and the actual time
    with the enable switch held (s), the plan's delay (s) and the patient's peak low-passed
    strap force (N; an effort-paced patient's only)."""
    clock = SimClock()
    dev = MockDevice(patient, clock=clock)
    if comfortable_n is not None:
        dev.patient.cfg = replace(dev.patient.cfg, comfortable_force_n=comfortable_n)
    core = LoopCore(dev.arm, LoopConfig())
    runner = SimRunner(core, dev, clock)
    runner.send(SetMode(mode))
    runner.run(1.0)
    cfg = dev.cfg
    start = clock.now()
    end = dev.perform([Move(spec.peg_target(1, cfg.device_height_m, cfg.side, standoff_m=0.03)), Move(None)])
    planned = end - start - cfg.reaction_s  # pressed after its reaction time, released at the plan's end
    pressed, released, peak = None, None, 0.0
    while released is None and clock.now() < end + 30.0:
        runner.run(0.01)
        pt = dev.patient
        peak = max(peak, pt._felt_lp_n)
        if pressed is None and pt.enable:
            pressed = clock.now()
        elif pressed is not None and not pt.enable:
            released = clock.now()
    assert pressed is not None and released is not None, "the reach never ended"
    return {"planned_s": planned, "held_s": released - pressed, "delay_s": dev.patient.plan_delay_s, "peak_n": peak}


def test_an_effort_paced_patient_is_slower_where_the_device_makes_it_push_harder():
    manual = _reach("manual", "p04_constant_swivel")  # the motors off: it carries the device
    gravity = _reach("gravity", "p04_constant_swivel")  # the device's weight held by the motors
    assert manual["peak_n"] > 1.5 * 20.0 and gravity["peak_n"] < manual["peak_n"] - 10.0, (manual, gravity)
    # the motors off, it pushed beyond its 20 N and took longer than it planned, by its plan's delay
    assert manual["delay_s"] > 1.0
    assert manual["held_s"] == pytest.approx(manual["planned_s"] + manual["delay_s"], abs=0.02)
    assert gravity["held_s"] == pytest.approx(gravity["planned_s"] + gravity["delay_s"], abs=0.02)
    assert gravity["held_s"] < manual["held_s"] - 3.0


def test_a_plan_paced_patient_keeps_its_plan_whatever_the_device_asks():
    manual = _reach("manual", "p04_constant_swivel", comfortable_n=0.0)
    assert manual["delay_s"] == 0.0
    assert manual["held_s"] == pytest.approx(manual["planned_s"], abs=0.02)
