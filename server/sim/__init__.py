"""Plant simulation: the mock EXO-UL7 with its virtual patient strapped in (docs/mock-device.md).
It implements the ``server.devices.base.Device`` protocol and imports only ``controller`` and
the device layer (``server.devices``)."""

from server.sim.mock import MOTOR_TORQUE_LIMIT_NM, STRAPS, DeviceParams, MockDevice, Move, Plate, wall_clock_mock

__all__ = ["MockDevice", "Move", "Plate", "DeviceParams", "MOTOR_TORQUE_LIMIT_NM", "STRAPS", "wall_clock_mock"]
