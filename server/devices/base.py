"""The ``Device`` protocol every backend implements, and the ``Sample`` it reads.

A backend only reads and writes; decoupling, kinematics, control and safety live above it. The
four wrenches are in their own sensor frames (``controller.model.SENSOR_NAMES`` order), forces in
newtons first, then torques in newton-metres. Drive status words are CiA 402 statuswords.
"""

from __future__ import annotations

import importlib
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from controller.errors import InputError

N_SENSORS = 4


class DriveState:
    """CiA 402 statusword bits (the subset the loop needs)."""

    READY_TO_SWITCH_ON = 0x0001
    SWITCHED_ON = 0x0002
    OPERATION_ENABLED = 0x0004
    FAULT = 0x0008
    VOLTAGE_ENABLED = 0x0010
    QUICK_STOP = 0x0020
    MASK = 0x006F
    ENABLED_WORD = 0x0027  # statusword & MASK when in OPERATION ENABLED

    @staticmethod
    def enabled(word: int) -> bool:
        return (int(word) & DriveState.MASK) == DriveState.ENABLED_WORD

    @staticmethod
    def faulted(word: int) -> bool:
        return bool(int(word) & DriveState.FAULT)


class Sample(NamedTuple):
    """One reading of the whole device.

    t_s: the device's monotonic timestamp (s). seq: increments by one per new reading; a repeat
    means the device produced no new data (stale). wrenches_in_sensor: (4, 6) [f (N), tau (N m)]
    per sensor in its own frame. emg_v: (n, channels) raw amplifier output (V) since the last
    read, at emg_rate_hz. enable: the patient's enable (dead-man) switch is pressed.
    drive_status: (7,) CiA 402 statuswords. brakes_engaged: the brakes hold the joints.
    (A named tuple: immutable, and made in a fraction of a frozen dataclass's time, once a tick.)
    """

    t_s: float
    seq: int
    angle_motor_rad: np.ndarray
    velocity_motor_radps: np.ndarray
    wrenches_in_sensor: np.ndarray
    emg_v: np.ndarray
    emg_rate_hz: float
    enable: bool
    drive_status: np.ndarray
    brakes_engaged: bool


@runtime_checkable
class Device(Protocol):
    """What the hardware loop needs of a device. ``write`` takes motor torques (N m, (7,))."""

    side: str

    def read(self) -> Sample: ...

    def write(self, torque_motor_nm: np.ndarray) -> None: ...

    def set_brakes(self, engaged: bool) -> None: ...

    def close(self) -> None: ...


BACKENDS = {
    "mock": "server.sim:MockDevice",
    "mock-process": "server.sim.remote:RemoteMockDevice",  # the mock in a process of its own (real time)
    "mock-bilateral": "server.sim.bilateral:BilateralMock",  # both arms, one patient (issue 18)
    "mock-bilateral-process": "server.sim.remote:RemoteBilateralMock",  # the two-arm mock in its own process (real time)
    "can-pair": "server.devices.pair:can_pair",  # both arms over CAN: a CanDevice per arm (docs/can.md)
    "can": "server.devices.can:CanDevice",
}


def open_device(name: str, **options) -> Device:
    """Open the backend called ``name`` (``mock``, ``mock-process`` or ``can``) with its options."""
    if name not in BACKENDS:
        raise InputError("device", f"is {name!r}", " or ".join(repr(b) for b in BACKENDS))
    module, cls = BACKENDS[name].split(":")
    try:
        backend = getattr(importlib.import_module(module), cls)
    except ImportError as e:  # a backend whose module is not installed or not built yet
        raise InputError("device", f"backend {name!r} is not available ({e})", "mock") from None
    return backend(**options)
