"""Device backends behind one small protocol (``server.devices.base``), chosen by name."""

from server.devices.base import BACKENDS, Device, DriveState, Sample, open_device

__all__ = ["BACKENDS", "Device", "DriveState", "Sample", "open_device"]
