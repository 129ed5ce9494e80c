"""Any CAN frame on any of the device's buses (issue 17, item 3, property-based): the driver never
raises, keeps reading, and is either still under its commands or in the safe state with the
reason logged; a deliberate reset brings it back. On python-can's virtual bus against the
emulated device (tests/server/test_can.py's rig)."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from server.devices.base import DriveState
from server.devices.can import DEFAULT_COUNTS_PER_RAD, DEFAULT_RATED_TORQUE_NM, CanDevice
from server.devices.can.emulator import EmulatedExo
from server.devices.clock import SimClock
from server.sim import MockDevice
from tests.server.test_can import ENCODER_ZERO, RATE_HZ, channels, cycle

_RIG: dict = {}


def _rig():
    if not _RIG:
        ch = channels()
        mock = MockDevice(patient=None, clock=SimClock())
        emu = EmulatedExo(mock, ch, RATE_HZ, DEFAULT_COUNTS_PER_RAD, DEFAULT_RATED_TORQUE_NM, ENCODER_ZERO)
        dev = CanDevice(channels=ch, rate_hz=RATE_HZ, home_offset_counts=(-ENCODER_ZERO).tolist())
        _RIG.update(mock=mock, emu=emu, dev=dev)
    return _RIG["emu"], _RIG["dev"]


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])  # the same 60 frames on every run
@given(bus=st.integers(0, 2), cob=st.integers(0, 0x7FF), data=st.binary(min_size=0, max_size=8))
def test_any_frame_leaves_the_driver_reading_and_either_commanding_or_safe(bus, cob, data):
    emu, dev = _rig()
    emu.send(bus, cob, data)
    s = cycle(dev, 2, tau=np.full(7, 0.05))
    assert s is not None and s.seq > 0
    if dev.fault_reason is None:
        assert np.all(dev.torque_cmd == 0.05)  # still under its commands
    else:  # the safe state, with its reason
        assert dev.brakes_cmd and np.all(dev.torque_cmd == 0.0) and s.brakes_engaged
        dev.reset()
        s = cycle(dev, 10)
        assert dev.fault_reason is None, dev.errors
        assert all(DriveState.enabled(w) for w in s.drive_status)


def teardown_module(module):
    if _RIG:
        _RIG["dev"].close()
        _RIG["emu"].close()
        _RIG.clear()
