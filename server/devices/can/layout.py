"""The CAN frame layout of EXO-UL7: CiA 301/402 for the seven drives, our own frames for the
force/torque sensors and the I/O node (enable switch, brakes). Pure data and codecs; the bus
budget of each layout is computed here (docs/can.md prints it).

Drives (node ids 1..7, Maxon EPOS-class, cyclic synchronous torque mode, CiA 402):
  SYNC   0x080            master -> all, starts a cycle
  EMCY   0x080 + id       drive -> master: error code u16, error register u8, 5 vendor bytes
  TPDO1  0x180 + id       statusword u16, position actual i32 (counts), torque actual i16 (per mille)
  TPDO2  0x280 + id       velocity actual i32 (counts/s)
  RPDO1  0x200 + id       controlword u16, target torque i16 (per mille of rated torque)
  SDO    0x600/0x580 + id configuration (mapping, mode of operation, home offset, the reaction
                          to a lost master: consumer heartbeat time 0x1016:01, abort connection
                          option code 0x6007 = 1, fault)
  NMT    0x000            start, stop, pre-operational
  HB     0x700 + 0x7F     master's heartbeat (state 0x05, operational) every 10 ms on every channel;
                          a drive that misses it for 100 ms faults (EMCY 0x8130), and the I/O node
                          engages the brakes

Force/torque sensors k = 0..3 (upper arm, forearm, handle, tip), little endian, sent on SYNC:
  0x1A0 + k  force    fx, fy, fz i16 counts, seq u8, status u8
  0x1B0 + k  torque   tx, ty, tz i16 counts, seq u8, status u8
  A count of -32768 means "no value" (the sensor's NaN); +-32767 is saturation. Status bit 0:
  the sensor reports an internal error. wrench = C @ counts * scale (C: the 6x6 calibration
  matrix of the sensor's certificate, identity by default; scale N or N m per count).

I/O node (id 0x30):
  0x1C0  switch   enable u8 (bit 0 pressed), brakes engaged u8, seq u8     (sent on SYNC)
  0x230  brakes   engage u8 (1 = on)                                        (master -> node)

EMG is not on CAN: the amplifier is a separate source (docs/can.md).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, replace

N_DRIVES = 7
SYNC_ID = 0x080
EMCY_BASE, TPDO1_BASE, TPDO2_BASE, RPDO1_BASE = 0x080, 0x180, 0x280, 0x200
SDO_TX_BASE, SDO_RX_BASE, HEARTBEAT_BASE = 0x580, 0x600, 0x700
FORCE_BASE, TORQUE_BASE = 0x1A0, 0x1B0
SWITCH_ID, BRAKE_ID = 0x1C0, 0x230
IO_NODE = 0x30
NO_VALUE = -32768
SATURATED = 32767

# CiA 402 objects
CONTROLWORD, STATUSWORD = 0x6040, 0x6041
MODES_OF_OPERATION, MODES_DISPLAY = 0x6060, 0x6061
POSITION_ACTUAL, VELOCITY_ACTUAL = 0x6064, 0x606C
TARGET_TORQUE, TORQUE_ACTUAL, MAX_TORQUE = 0x6071, 0x6077, 0x6072
HOME_OFFSET = 0x607C
MOTOR_RATED_TORQUE = 0x6076  # mN m
CST_MODE = 10  # cyclic synchronous torque

# The reaction to a lost master (CiA 301 heartbeat consumer, CiA 402 abort connection option)
CONSUMER_HEARTBEAT_TIME, ABORT_CONNECTION_OPTION = 0x1016, 0x6007
MASTER_NODE_ID = 0x7F
MASTER_HEARTBEAT_PERIOD_S = 0.010
MASTER_LOST_AFTER_MS = 100  # ten heartbeats: a cycle of the emulated bus takes ~4 ms of wall time
ABORT_FAULT = 1  # 0x6007 = 1: "fault signal", the drive goes to FAULT (power stage off) until reset
EMCY_HEARTBEAT_LOST = 0x8130  # CiA 301: life guard or heartbeat error
OPERATIONAL_STATE = 0x05

TPDO1 = struct.Struct("<Hih")
TPDO2 = struct.Struct("<i")
RPDO1 = struct.Struct("<Hh")
SENSOR = struct.Struct("<hhhBB")
SWITCH = struct.Struct("<BBB")
EMCY = struct.Struct("<HB5s")

# PDO mappings the master writes over SDO (index << 16 | subindex << 8 | bits)
RPDO1_MAP = ((CONTROLWORD, 0, 16), (TARGET_TORQUE, 0, 16))
TPDO1_MAP = ((STATUSWORD, 0, 16), (POSITION_ACTUAL, 0, 32), (TORQUE_ACTUAL, 0, 16))
TPDO2_MAP = ((VELOCITY_ACTUAL, 0, 32),)


def map_entry(index: int, subindex: int, bits: int) -> int:
    return (index << 16) | (subindex << 8) | bits


# ---------------------------------------------------------------- bus budget
def frame_bits(payload_bytes: int, fd: bool = False, data_bitrate_ratio: float = 1.0) -> float:
    """Worst-case bits on the wire of one standard-id (11-bit) frame, in arbitration-bit times.

    Classic CAN: 47 bits of framing + 8 per data byte, plus worst-case bit stuffing of the 34 +
    8n stuffable bits (one stuff bit per 4 after the first): 47 + 8n + floor((34 + 8n - 1) / 4).
    CAN FD (ISO 11898-1:2015): the arbitration phase (~29 bits incl. stuffing, + 3 bits of
    intermission) at the nominal rate and the data phase (control, data, CRC-17/21 with fixed
    stuff bits, ~ 8n + 28 + n/4*... approximated as 1.25 * (8n + 28)) at the data rate."""
    if not fd:
        return 47 + 8 * payload_bytes + (34 + 8 * payload_bytes - 1) // 4
    n = fd_length(payload_bytes)
    crc = 17 if n <= 16 else 21
    data_phase = 1.25 * (8 * n + crc + 12)
    return 32.0 + data_phase / data_bitrate_ratio


def fd_length(n: int) -> int:
    """CAN FD data lengths: 0-8, 12, 16, 20, 24, 32, 48, 64."""
    for size in (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64):
        if n <= size:
            return size
    raise ValueError(f"{n} bytes do not fit one CAN FD frame (64 at most)")


@dataclass(frozen=True)
class ChannelLoad:
    name: str
    frames_per_tick: int
    bits_per_tick: float
    load: float  # fraction of the bus at the given rate


def classic_frames(drives: list[int], sensors: list[int], io: bool, sync: bool = True) -> list[int]:
    """Payload sizes of one cycle's frames on a classic-CAN channel."""
    sizes = [0] if sync else []
    for _ in drives:
        sizes += [RPDO1.size, TPDO1.size, TPDO2.size]
    for _ in sensors:
        sizes += [SENSOR.size, SENSOR.size]
    if io:
        sizes += [SWITCH.size]
    return sizes


def channel_load(name: str, sizes: list[int], rate_hz: float, bitrate: float, fd: bool = False,
                 data_bitrate: float | None = None) -> ChannelLoad:
    ratio = (data_bitrate or bitrate) / bitrate
    bits = sum(frame_bits(s, fd, ratio) for s in sizes)
    return ChannelLoad(name, len(sizes), bits, bits * rate_hz / bitrate)


def budget(rate_hz: float = 1000.0) -> dict:
    """The bus load of the layouts docs/can.md compares, at ``rate_hz``."""
    all_drives, all_sensors = list(range(1, 8)), list(range(4))
    one = [channel_load("one bus", classic_frames(all_drives, all_sensors, True), rate_hz, 1e6)]
    three = [channel_load("drives 1-4", classic_frames([1, 2, 3, 4], [], False), rate_hz, 1e6),
             channel_load("drives 5-7 + I/O", classic_frames([5, 6, 7], [], True), rate_hz, 1e6),
             channel_load("sensors", classic_frames([], all_sensors, False), rate_hz, 1e6)]
    six = [channel_load("drives 1-2", classic_frames([1, 2], [], False), rate_hz, 1e6),
           channel_load("drives 3-4", classic_frames([3, 4], [], False), rate_hz, 1e6),
           channel_load("drives 5-6", classic_frames([5, 6], [], False), rate_hz, 1e6),
           channel_load("drive 7 + I/O", classic_frames([7], [], True), rate_hz, 1e6),
           channel_load("sensors 0-1", classic_frames([], [0, 1], False), rate_hz, 1e6),
           channel_load("sensors 2-3", classic_frames([], [2, 3], False), rate_hz, 1e6)]
    # CAN FD, one bus, 1 Mbit/s arbitration and 5 Mbit/s data: the drives keep their CiA 402
    # PDOs (8 bytes at most) and the four sensors' 24 counts (i16), one seq and status byte and
    # the switch share one 64-byte frame (53 bytes used).
    fd_sizes = [0] + [RPDO1.size, TPDO1.size, TPDO2.size] * 7 + [4 * 6 * 2 + 2 + SWITCH.size]
    fd = [channel_load("CAN FD 1/5 Mbit/s", fd_sizes, rate_hz, 1e6, fd=True, data_bitrate=5e6)]
    # both arms (issue 18): a channel set per arm, node ids 1-7 and sensors 0-3 on each, so each
    # arm's buses carry one arm's frames: 14 drives and 8 sensors on six classic buses at 500 Hz
    two = [replace(row, name=f"{side} arm: {row.name}") for side in ("right", "left") for row in three]
    return {"rate_hz": rate_hz, "layouts": {"one classic bus": one, "three classic buses": three,
                                            "six classic buses": six, "one CAN FD bus": fd,
                                            "two arms, three classic buses each": two}}
