"""The CAN configuration file (`serve --device-config FILE`): its ``[can]`` table checked before
any process starts (docs/can.md has the keys and the layout they describe)."""

from __future__ import annotations

from pathlib import Path

from controller import model, validate
from controller.errors import InputError

CONFIG_KEYS = ("side", "channels", "rate_hz", "counts_per_rad", "rated_torque_nm", "home_offset_counts",
               "sensor_scale", "calibration")
CHANNEL_KEYS = ("interface", "channel", "port", "bitrate", "fd", "data_bitrate", "drives", "sensors", "io")


def check_channel_keys(c: int, ch: dict) -> None:
    for key in ch:
        if key not in CHANNEL_KEYS:
            raise InputError(f"channels[{c}].{key}", "is not a channel key", ", ".join(CHANNEL_KEYS))


def read_config(path) -> dict:
    """A CAN configuration file's ``[can]`` table: nothing but ``[can]`` at the top (a setting
    outside it was silently ignored, and the drives were then configured with the defaults), only
    known keys, a known side, a rate and channels of the right shape. Errors name the key and what
    is allowed."""
    doc = validate.toml_file(path, "--device-config", Path(path).parent, "CAN configuration")[0]
    for key in doc:
        if key != "can":
            raise InputError(f"--device-config: {key}", "is outside the [can] table", "settings under [can]: "
                             + ", ".join(CONFIG_KEYS))
    can = doc.get("can", {})
    if not isinstance(can, dict):
        raise InputError("--device-config: can", "is not a table", "[can] with " + ", ".join(CONFIG_KEYS))
    for key in can:
        if key not in CONFIG_KEYS:
            raise InputError(f"[can].{key}", "is not a CAN configuration key", ", ".join(CONFIG_KEYS))
    if "side" in can:
        validate.choice(can["side"], "[can].side", model.SIDES)
    if "rate_hz" in can:
        validate.scalar(can["rate_hz"], "[can].rate_hz", 50.0, 2000.0, " Hz")
    channels = can.get("channels", [])
    if not isinstance(channels, list) or not all(isinstance(ch, dict) for ch in channels):
        raise InputError("[can].channels", "is not a list of tables", "[[can.channels]] tables with "
                         + ", ".join(CHANNEL_KEYS))
    for c, ch in enumerate(channels):
        check_channel_keys(c, ch)
    return can
