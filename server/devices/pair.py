"""Two one-arm devices as one two-arm ``Device`` (issue 18): ``read`` gives a sample per arm,
``write`` and ``set_brakes`` take one per arm (or one brake state for both), in ``SIDES`` order
(right, left), as ``server.realtime.loop.LoopCore`` ticks them. The two-arm mock
(``server.sim.bilateral``) and the CAN driver's two arms (``open_device("can-pair", right={...},
left={...})``: a ``CanDevice`` per arm, each on its own channels, docs/can.md) are both this."""

from __future__ import annotations

import numpy as np

from controller import model
from controller.errors import InputError

SIDES = ("right", "left")


class DevicePair:
    """``devices``: side -> a one-arm device. ``affected_side``: the patient's treated arm."""

    sides = SIDES

    def __init__(self, devices: dict, affected_side: str = "right", shoulder_width_m: float = 0.40):
        if set(devices) != set(SIDES):
            raise InputError("devices", f"are {sorted(devices)}", "one device per arm: right and left")
        if affected_side not in SIDES:
            raise InputError("affected_side", f"is {affected_side!r}", "right or left")
        self.devices = dict(devices)
        self.arms = tuple(getattr(self.devices[s], "arm", None) or model.arm(s) for s in SIDES)
        self.affected_side = affected_side
        self.unaffected_side = "left" if affected_side == "right" else "right"
        self.side = affected_side  # the treated arm (what a one-arm caller asks of a device)
        self.shoulder_width_m = float(shoulder_width_m)
        self.closed = False

    def read(self) -> list:
        return [self.devices[s].read() for s in SIDES]

    def write(self, torque_motor_nm) -> None:
        for s, tau in zip(SIDES, self._per_arm(torque_motor_nm, "torque_motor_nm")):
            self.devices[s].write(tau)

    def set_brakes(self, engaged) -> None:
        if isinstance(engaged, (bool, np.bool_)):
            engaged = [bool(engaged)] * 2
        for s, e in zip(SIDES, self._per_arm(engaged, "brakes")):
            self.devices[s].set_brakes(bool(e))

    def close(self) -> None:
        for d in self.devices.values():
            d.close()
        self.closed = True

    def reset(self) -> None:
        """The loop's deliberate reset, passed to each arm's backend that has a latch of its own."""
        for d in self.devices.values():
            if getattr(type(d), "reset", None) is not None:
                d.reset()

    @staticmethod
    def _per_arm(values, field: str) -> list:
        if not isinstance(values, (list, tuple)) or len(values) != 2:
            raise InputError(field, f"is {type(values).__name__}", "a list of two, one per arm (right, left)")
        return list(values)


def can_pair(right: dict, left: dict, affected_side: str = "right", shoulder_width_m: float = 0.40) -> DevicePair:
    """The CAN driver for both arms: a ``CanDevice`` per arm with its own options (channels, a
    configuration file); the sides are set here. The first arm's drives hear no master heartbeat
    while the second's are configured over SDO, so they start latched (EMCY 0x8130): the loop's
    first deliberate reset walks them back (docs/can.md, open)."""
    from server.devices.can import CanDevice

    pair = DevicePair({"right": CanDevice(**dict(right, side="right")), "left": CanDevice(**dict(left, side="left"))},
                      affected_side, shoulder_width_m)
    return pair
