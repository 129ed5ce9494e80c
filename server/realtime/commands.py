"""Commands from the server to the loop, taken at tick boundaries (pickled through a pipe to the
loop's process in real time). Plain frozen data."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class SetMode:
    """Switch the treatment mode (bumpless). ``params``: the mode's scalar parameters; ``data``:
    its array parameters (a patient's fits), already checked by the server."""

    name: str
    params: dict = field(default_factory=dict)
    data: dict = field(default_factory=dict)


@dataclass(frozen=True)
class EStop:
    source: str = "server"


@dataclass(frozen=True)
class Reset:
    pass


@dataclass(frozen=True)
class Tare:
    """Zero the force sensors: their present reading becomes the offset."""


@dataclass(frozen=True)
class ClientLost:
    """The controlling UI client went away: a moving device goes to a safe hold."""


@dataclass(frozen=True)
class Stop:
    pass


@dataclass(frozen=True)
class DeviceCall:
    """A call on the device itself (mock-only extras such as ``perform`` or ``inject``), made
    between ticks in the process that owns the device."""

    method: str
    args: tuple = ()


__all__ = ["SetMode", "EStop", "Reset", "Tare", "ClientLost", "Stop", "DeviceCall"]
