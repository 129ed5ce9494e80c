"""The CAN configuration file (`serve --device-config FILE`): its ``[can]`` table checked before
any process starts (docs/can.md has the keys and the layout they describe): one arm's keys, or
both arms' under ``[can.right]`` and ``[can.left]``."""

from __future__ import annotations

from pathlib import Path

from controller import model, validate
from controller.errors import InputError

CONFIG_KEYS = ("side", "channels", "rate_hz", "counts_per_rad", "rated_torque_nm", "home_offset_counts",
               "sensor_scale", "calibration")
PAIR_KEYS = ("right", "left", "affected_side", "shoulder_width_m")
DEFAULT_RATE_HZ = 500.0  # CanDevice's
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
    if any(side in can for side in model.SIDES):
        return _pair(can)
    return _arm(can, "[can]", CONFIG_KEYS)


def _arm(table: dict, where: str, keys: tuple) -> dict:
    """One arm's table: only ``keys``, a known side, a rate and channels of the right shape."""
    for key in table:
        if key not in keys:
            raise InputError(f"{where}.{key}", "is not a CAN configuration key", ", ".join(keys))
    if "side" in table:
        validate.choice(table["side"], f"{where}.side", model.SIDES)
    if "rate_hz" in table:
        validate.scalar(table["rate_hz"], f"{where}.rate_hz", 50.0, 2000.0, " Hz")
    channels = table.get("channels", [])
    if not isinstance(channels, list) or not all(isinstance(ch, dict) for ch in channels):
        raise InputError(f"{where}.channels", "is not a list of tables", f"[[{where[1:-1]}.channels]] tables with "
                         + ", ".join(CHANNEL_KEYS))
    for c, ch in enumerate(channels):
        check_channel_keys(c, ch)
    return table


def _pair(can: dict) -> dict:
    """Both arms (issue 18; docs/can.md): ``[can.right]`` and ``[can.left]``, each one arm's keys
    but its side, on channels of its own, at one rate; ``affected_side`` and ``shoulder_width_m``
    beside them. Returns ``server.devices.pair.can_pair``'s options."""
    for key in can:
        if key not in PAIR_KEYS:
            raise InputError(f"[can].{key}", "is not a key of a two-arm configuration", ", ".join(PAIR_KEYS)
                             + " (one arm's keys go under [can.right] and [can.left])")
    arm_keys = tuple(k for k in CONFIG_KEYS if k != "side")
    out = {}
    for side in model.SIDES:
        table = can.get(side)
        if not isinstance(table, dict):
            raise InputError(f"[can.{side}]", "is missing" if table is None else "is not a table",
                             "a table for each arm, [can.right] and [can.left]")
        out[side] = dict(_arm(table, f"[can.{side}]", arm_keys))
        if not out[side].get("channels"):
            raise InputError(f"[can.{side}].channels", "are missing", "the arm's own [[can." + side + ".channels]]")
    rates = {side: out[side].get("rate_hz", DEFAULT_RATE_HZ) for side in model.SIDES}
    if rates["right"] != rates["left"]:
        raise InputError("[can.left].rate_hz", f"is {rates['left']:g} Hz, the right arm's {rates['right']:g} Hz",
                         "one rate for both arms (one loop ticks them)")
    names = [(ch.get("interface", "virtual"), ch.get("channel")) for side in model.SIDES
             for ch in out[side].get("channels", [])]
    if len(names) != len(set(names)):
        raise InputError("[can.left].channels", "share a channel with the right arm's",
                         "channels of its own for each arm (node ids repeat per arm)")
    out["affected_side"] = validate.choice(can.get("affected_side", "right"), "[can].affected_side", model.SIDES)
    out["shoulder_width_m"] = validate.scalar(can.get("shoulder_width_m", 0.40), "[can].shoulder_width_m", 0.2, 0.7,
                                              " m")
    return out
