"""The CAN backend of the ``Device`` protocol: the real EXO-UL7 over python-can.

Setup (in the constructor): for each drive, over SDO with ``canopen`` (NMT pre-operational
first): mode of operation = cyclic synchronous torque, RPDO1 = controlword + target torque,
TPDO1 = statusword + position + torque, TPDO2 = velocity, both sent on every SYNC, and the home
offset; then NMT start, and the CiA 402 state machine is walked to OPERATION ENABLED with
SYNC-driven cycles (``cia402.controlword_towards``); a drive that does not get there raises
``DeviceFault`` naming it and its state.

Each tick: ``read`` drains the frames received since the last one (a ``can.BufferedReader`` on
each channel's notifier) and decodes them; ``write`` sends each drive its RPDO, the brake
command, then SYNC on every channel. Every bad frame (malformed, short, out of order, an
unknown id, a sensor's no-value or saturated count, a drive's EMCY or FAULT state, feedback
missing for ``STALE_CYCLES`` cycles in a row) is logged with what was wrong and latches the safe state: zero
torque, drives disabled (quick stop), brakes on; the Sample then reports the affected drives
as faulted and bad sensors as NaN, which the safety supervisor latches as its own faults.
Nothing raises from ``read``/``write``: an exception must never kill the loop.

Configuration: ``channels`` (list of {interface, channel, bitrate, fd, drives, sensors, io}),
``rate_hz``, ``counts_per_rad``, ``rated_torque_nm``, ``home_offset_counts``, ``sensor_scale``,
``calibration``, or ``config`` = a TOML file with the same keys (``serve --device-config``).
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
import collections

import can
import canopen
import numpy as np

from controller.errors import DeviceFault, InputError
from server.devices.base import DriveState, Sample
from server.devices.can import cia402
from server.devices.can import layout as L
from server.devices.can.config import check_channel_keys, read_config

log = logging.getLogger("exo.can")

STALE_CYCLES = 3
ENABLE_CYCLES = 200
# Three classic 1 Mbit/s channels at 500 Hz: the layout docs/can.md shows fits (worst-case load < 75 %).
DEFAULT_CHANNELS = (
    {"interface": "virtual", "channel": "exo-drives-a", "bitrate": 1_000_000, "drives": [1, 2, 3, 4]},
    {"interface": "virtual", "channel": "exo-drives-b", "bitrate": 1_000_000, "drives": [5, 6, 7], "io": True},
    {"interface": "virtual", "channel": "exo-sensors", "bitrate": 1_000_000, "sensors": True},
)
LATENCY_SAMPLES = 10_000  # the round trips kept for latency_summary (the last 20 s at 500 Hz)
DEFAULT_RATED_TORQUE_NM = (0.4, 0.4, 0.4, 0.4, 0.1, 0.1, 0.1)
DEFAULT_COUNTS_PER_RAD = 40000 / (2 * math.pi)  # 10,000-line encoder, quadrature
DEFAULT_SENSOR_SCALE = (0.01, 0.01, 0.01, 0.0005, 0.0005, 0.0005)  # N, N m per count


class CanDevice:
    max_feedback_gap_ticks = STALE_CYCLES  # the supervisor's stale-feedback limit for this backend

    def __init__(self, side: str = "right", channels=DEFAULT_CHANNELS, rate_hz: float = 500.0,
                 counts_per_rad: float = DEFAULT_COUNTS_PER_RAD, rated_torque_nm=DEFAULT_RATED_TORQUE_NM,
                 home_offset_counts=(0,) * 7, sensor_scale=DEFAULT_SENSOR_SCALE, calibration=None,
                 emg_source=None, sdo_timeout_s: float = 0.5, config: str | None = None, clock=None):
        if config is not None:
            doc = read_config(config)
            side = doc.get("side", side)
            channels = doc.get("channels", channels)
            rate_hz = doc.get("rate_hz", rate_hz)
            counts_per_rad = doc.get("counts_per_rad", counts_per_rad)
            rated_torque_nm = doc.get("rated_torque_nm", rated_torque_nm)
            home_offset_counts = doc.get("home_offset_counts", home_offset_counts)
            sensor_scale = doc.get("sensor_scale", sensor_scale)
            calibration = doc.get("calibration", calibration)
        self.side = side
        self.rate_hz = float(rate_hz)
        self.counts_per_rad = float(counts_per_rad)
        self.rated = np.asarray(rated_torque_nm, dtype=float)
        self.rated_list = self.rated.tolist()
        self.home = [int(h) for h in home_offset_counts]
        self.scale = np.asarray(sensor_scale, dtype=float)
        self.calibration = np.asarray(calibration if calibration is not None else np.eye(6), dtype=float)
        if self.rated.shape != (7,) or np.any(self.rated <= 0):
            raise InputError("rated_torque_nm", f"is {self.rated.tolist()}", "7 positive motor torques, N m")
        if len(self.home) != 7:
            raise InputError("home_offset_counts", f"has {len(self.home)} values", "7 integers")
        self.emg_source = emg_source
        self.clock = clock
        self.channels: list[dict] = []
        self.drive_channel: dict[int, int] = {}
        self.sensor_channel = self.io_channel = None
        self.fault_reason: str | None = None
        self.status = np.zeros(7, dtype=np.uint16)
        self.position = np.zeros(7)
        self.velocity = np.zeros(7)
        self.last_seen = np.full(7, -1, dtype=np.int64)  # cycle of each drive's last TPDO1
        self.drive_faulted = np.zeros(7, dtype=bool)
        self.counts = np.zeros((4, 6))
        self.sensor_bad = np.zeros(4, dtype=bool)
        self.sensor_seq = np.full((4, 2), -1)
        self.sensor_seen = np.full(4, -1, dtype=np.int64)
        self.enable = False
        self.brakes_reported = True
        self.io_seq = -1
        self.brakes_cmd = True
        self.cycle = 0
        self.seq = 0
        self.torque_cmd = np.zeros(7)
        self.latency_s: collections.deque = collections.deque(maxlen=LATENCY_SAMPLES)  # bounded: runs for hours
        self._sync_sent_at = None
        self._heartbeat_at = -math.inf  # the master heartbeat last sent (time.monotonic)
        self.errors: list[str] = []
        self.feedback_frames = 0  # drive, sensor and switch frames decoded
        self.closed = False
        self._keeper: threading.Thread | None = None
        self._keeper_stop = threading.Event()
        self._keeper_lock = threading.Lock()
        try:
            self._open(channels, sdo_timeout_s)
            self._configure()
            self._enable()
        except Exception:
            self.close()
            raise
        self._keeper = threading.Thread(target=self._keep_heartbeat, name="can-heartbeat", daemon=True)
        self._keeper.start()

    # ------------------------------------------------------------------ setup
    def _open(self, channels, sdo_timeout_s) -> None:
        seen = set()
        for c, ch in enumerate(channels):
            check_channel_keys(c, ch)
            drives = [int(d) for d in ch.get("drives", [])]
            for d in drives:
                if not 1 <= d <= 7 or d in seen:
                    raise InputError(f"channels[{c}].drives", f"has {d}", "each node id 1..7 once")
                seen.add(d)
            kwargs = {"interface": ch.get("interface", "virtual"), "channel": ch["channel"],
                      "receive_own_messages": False}
            if "port" in ch:  # udp_multicast: python-can's virtual bus across processes
                kwargs["port"] = int(ch["port"])
            if kwargs["interface"] not in ("virtual", "udp_multicast"):
                kwargs["bitrate"] = int(ch.get("bitrate", 1_000_000))
                if ch.get("fd"):
                    kwargs.update(fd=True, data_bitrate=int(ch.get("data_bitrate", 5_000_000)))
            bus = can.Bus(**kwargs)
            net = canopen.Network(bus)
            net.NOTIFIER_CYCLE = 0.02  # so that stopping the notifier after setup is quick
            reader = can.BufferedReader()
            net.listeners.append(reader)
            net.connect()
            nodes = {}
            for d in drives:
                node = canopen.RemoteNode(d, canopen.ObjectDictionary())
                net.add_node(node)
                node.sdo.RESPONSE_TIMEOUT = sdo_timeout_s
                nodes[d] = node
                self.drive_channel[d] = c
            if ch.get("sensors"):
                self.sensor_channel = c
            if ch.get("io"):
                self.io_channel = c
            self.channels.append({"net": net, "reader": reader, "nodes": nodes, "spec": dict(ch)})
        missing = sorted(set(range(1, 8)) - seen)
        if missing:
            raise InputError("channels", f"have no channel for drives {missing}", "every drive 1..7 on a channel")
        if self.sensor_channel is None or self.io_channel is None:
            raise InputError("channels", "lack the sensors or the I/O node", "one channel with sensors, one with io")

    def _configure(self) -> None:
        for ch in self.channels:
            for d, node in ch["nodes"].items():
                try:
                    node.nmt.state = "PRE-OPERATIONAL"
                    w = node.sdo.download
                    w(L.MODES_OF_OPERATION, 0, struct.pack("<b", L.CST_MODE))
                    for index, mapping in ((0x1600, L.RPDO1_MAP), (0x1A00, L.TPDO1_MAP), (0x1A01, L.TPDO2_MAP)):
                        w(index, 0, b"\0")
                        for s, (obj, sub, bits) in enumerate(mapping, start=1):
                            w(index, s, struct.pack("<I", L.map_entry(obj, sub, bits)))
                        w(index, 0, struct.pack("<B", len(mapping)))
                    for index in (0x1800, 0x1801):
                        w(index, 2, b"\x01")  # transmit on every SYNC
                    w(L.HOME_OFFSET, 0, struct.pack("<i", self.home[d - 1]))
                    # if this process dies or hangs, the drive itself must stop: it watches the
                    # master's heartbeat and faults when it misses it (from the first one on)
                    w(L.CONSUMER_HEARTBEAT_TIME, 1, struct.pack("<I", (L.MASTER_NODE_ID << 16) | L.MASTER_LOST_AFTER_MS))
                    w(L.ABORT_CONNECTION_OPTION, 0, struct.pack("<h", L.ABORT_FAULT))
                    node.nmt.state = "OPERATIONAL"
                except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as e:
                    raise DeviceFault(f"drive {d}: configuration over SDO failed ({e})") from None

    def _enable(self) -> None:
        """SYNC-driven cycles until every drive reports OPERATION ENABLED."""
        for _ in range(ENABLE_CYCLES):
            self._cycle_out(enable=True)
            time.sleep(1.0 / self.rate_hz)
            self._drain()
            if all(DriveState.enabled(w) for w in self.status) and np.all(self.last_seen >= 0):
                self.errors.clear()
                self.fault_reason = None
                self._go_direct()
                return
        stuck = [f"drive {j + 1}: {cia402.name(w)}" for j, w in enumerate(self.status) if not DriveState.enabled(w)]
        raise DeviceFault("the drives did not reach OPERATION ENABLED: " + ", ".join(stuck or ["no feedback"]))

    def _go_direct(self) -> None:
        """Setup is over (SDO is canopen's, through its notifier thread): from now on each tick
        reads its bus itself, with no thread in between (one thread less fighting the loop for
        the interpreter, and no queue hop per frame)."""
        for ch in self.channels:
            ch["net"].notifier.stop(timeout=1.0)
            reader = ch["reader"]
            while (msg := reader.get_message(timeout=0.0)) is not None:
                ch.setdefault("pending", []).append(msg)
            ch["direct"] = True

    def _keep_heartbeat(self) -> None:
        """The master's heartbeat from the end of set-up until the loop's first cycle (another
        arm's drives configured over SDO, the loop's kernels warming): the drives watch it from
        the first one on, and 100 ms without it faults them (EMCY 0x8130)."""
        while not self._keeper_stop.wait(L.MASTER_HEARTBEAT_PERIOD_S):
            with self._keeper_lock:
                if self._keeper_stop.is_set():
                    return
                try:
                    self._send_heartbeat(time.monotonic())
                except can.CanError:
                    return  # the loop's first cycle finds the drives faulted and says why

    def _stop_keeper(self) -> None:
        with self._keeper_lock:  # a heartbeat being sent finishes first; none after it
            self._keeper_stop.set()
        self._keeper = None

    def _send_heartbeat(self, now: float) -> None:
        self._heartbeat_at = now
        for ch in self.channels:
            ch["net"].send_message(L.HEARTBEAT_BASE + L.MASTER_NODE_ID, bytes([L.OPERATIONAL_STATE]))

    # ------------------------------------------------------------------ faults
    def _fault(self, reason: str, joint: int | None = None) -> None:
        """Log, latch, and fall to the safe state at once."""
        log.error("CAN: %s", reason)
        self.errors.append(reason)
        if joint is not None:
            self.drive_faulted[joint] = True
        if self.fault_reason is None:
            self.fault_reason = reason
            self.brakes_cmd = True
            self.torque_cmd[:] = 0.0
            try:
                self._cycle_out(enable=False, sync=False)
            except Exception as e:  # the bus itself failed: nothing more to send
                log.error("CAN: could not send the safe state (%s)", e)

    # ------------------------------------------------------------------ frames in
    def _drain(self) -> None:
        for c, ch in enumerate(self.channels):
            reader, bus, pending = ch["reader"], ch["net"].bus, ch.pop("pending", [])
            direct = ch.get("direct", False)
            while True:
                if pending:
                    msg = pending.pop(0)
                else:
                    msg = bus.recv(timeout=0.0) if direct else reader.get_message(timeout=0.0)
                if msg is None:
                    break
                try:
                    self._decode(c, msg)
                except Exception as e:  # a decoding bug must not kill the loop either
                    self._fault(f"frame 0x{msg.arbitration_id:03x} on channel {c} could not be decoded ({e})")

    def _decode(self, c: int, msg: can.Message) -> None:
        cob, data = msg.arbitration_id, bytes(msg.data)
        if msg.is_error_frame:
            self._fault(f"error frame on channel {c}")
            return
        if cob in (L.SYNC_ID, 0x000, L.BRAKE_ID) or L.SDO_TX_BASE <= cob < L.SDO_RX_BASE + 0x80 or \
                L.HEARTBEAT_BASE <= cob < L.HEARTBEAT_BASE + 0x80 or L.RPDO1_BASE < cob <= L.RPDO1_BASE + 7:
            return  # SDO and heartbeats are canopen's; SYNC, NMT, RPDOs and brakes are our own frames
        node = cob & 0x7F
        base = cob & ~0x7F
        if base in (L.TPDO1_BASE, L.TPDO2_BASE, L.EMCY_BASE) and 1 <= node <= 7:
            if self.drive_channel.get(node) != c:
                self._fault(f"drive {node} answered on channel {c}, not its own")
                return
            j = node - 1
            if base == L.EMCY_BASE:
                if len(data) >= 3:
                    code, reg, _ = L.EMCY.unpack(data.ljust(8, b"\0")[:8])
                    if code == 0:
                        return  # error reset / no error
                    self._fault(f"drive {node} EMCY 0x{code:04x} (error register 0x{reg:02x})", j)
                else:
                    self._fault(f"drive {node} EMCY frame too short ({len(data)} bytes)", j)
                return
            if base == L.TPDO1_BASE:
                if len(data) != L.TPDO1.size:
                    self._fault(f"drive {node} TPDO1 has {len(data)} bytes, expected {L.TPDO1.size}", j)
                    return
                sw, pos, _torque = L.TPDO1.unpack(data)
                self.feedback_frames += 1
                self.status[j] = sw
                self.position[j] = pos / self.counts_per_rad
                self.last_seen[j] = self.cycle
                if DriveState.faulted(sw) and not self.drive_faulted[j]:
                    self._fault(f"drive {node} reports {cia402.name(sw)} (statusword 0x{sw:04x})", j)
                if j == 0 and self._sync_sent_at is not None and msg.timestamp >= self._sync_sent_at:
                    # the last SYNC -> drive 1's answer to it (the frame's own timestamp)
                    self.latency_s.append(msg.timestamp - self._sync_sent_at)
                    self._sync_sent_at = None
                return
            if len(data) != L.TPDO2.size:
                self._fault(f"drive {node} TPDO2 has {len(data)} bytes, expected {L.TPDO2.size}", j)
                return
            self.velocity[j] = L.TPDO2.unpack(data)[0] / self.counts_per_rad
            self.feedback_frames += 1
            return
        if L.FORCE_BASE <= cob < L.FORCE_BASE + 4 or L.TORQUE_BASE <= cob < L.TORQUE_BASE + 4:
            self._sensor(c, cob, data)
            return
        if cob == L.SWITCH_ID:
            if c != self.io_channel or len(data) != L.SWITCH.size:
                self._fault(f"switch frame malformed ({len(data)} bytes on channel {c})")
                self.enable = False
                return
            en, br, seq = L.SWITCH.unpack(data)
            if self.io_seq >= 0 and seq != (self.io_seq + 1) & 0xFF:
                self._fault(f"switch frame out of order (seq {seq} after {self.io_seq})")
            self.io_seq = seq
            self.enable, self.brakes_reported = bool(en & 1), bool(br)
            self.feedback_frames += 1
            return
        self._fault(f"unknown CAN id 0x{cob:03x} on channel {c} (node {node} is not part of EXO-UL7)")

    def _sensor(self, c: int, cob: int, data: bytes) -> None:
        torque = cob >= L.TORQUE_BASE
        k = cob - (L.TORQUE_BASE if torque else L.FORCE_BASE)
        part = "torque" if torque else "force"
        if c != self.sensor_channel or len(data) != L.SENSOR.size:
            self.sensor_bad[k] = True
            self._fault(f"sensor {k} {part} frame malformed ({len(data)} bytes on channel {c}, expected "
                        f"{L.SENSOR.size} on {self.sensor_channel})")
            return
        a, b, z, seq, status = L.SENSOR.unpack(data)
        prev = self.sensor_seq[k, int(torque)]
        if prev >= 0 and seq != (prev + 1) & 0xFF:
            self.sensor_bad[k] = True
            self._fault(f"sensor {k} {part} frame out of order (seq {seq} after {prev})")
        self.sensor_seq[k, int(torque)] = seq
        vals = (a, b, z)
        if status & 1 or L.NO_VALUE in vals:
            self.sensor_bad[k] = True
            self._fault(f"sensor {k} {part}: no value (NaN) " + ("(sensor error flag)" if status & 1 else f"{vals}"))
        elif any(abs(v) >= L.SATURATED for v in vals):
            self.sensor_bad[k] = True
            self._fault(f"sensor {k} {part} count out of range {vals} (saturated at +-{L.SATURATED})")
        self.counts[k, 3 * int(torque):3 * int(torque) + 3] = vals
        self.sensor_seen[k] = self.cycle
        self.feedback_frames += 1

    # ------------------------------------------------------------------ frames out
    def _cycle_out(self, enable: bool, sync: bool = True) -> None:
        if self._keeper is not None:  # the loop's cycles carry the heartbeat from now on
            self._stop_keeper()
        now = time.monotonic()
        if now - self._heartbeat_at >= L.MASTER_HEARTBEAT_PERIOD_S:  # wall time, as the drives watch it
            self._send_heartbeat(now)
        for c, ch in enumerate(self.channels):
            net = ch["net"]
            for d in ch["nodes"]:
                j = d - 1
                if self.fault_reason is not None or not enable:
                    cw, permille = (cia402.QUICK_STOP if DriveState.enabled(self.status[j]) else
                                    cia402.DISABLE_VOLTAGE), 0
                else:
                    cw = cia402.controlword_towards(self.status[j])
                    permille = max(-1000, min(1000, round(float(self.torque_cmd[j]) / self.rated_list[j] * 1000))) \
                        if DriveState.enabled(self.status[j]) else 0
                net.send_message(L.RPDO1_BASE + d, L.RPDO1.pack(cw, permille))
            if c == self.io_channel:
                net.send_message(L.BRAKE_ID, bytes([1 if self.brakes_cmd or self.fault_reason else 0]))
        if sync:
            self._sync_sent_at = time.time()  # the clock python-can stamps frames with
            for ch in self.channels:
                ch["net"].send_message(L.SYNC_ID, b"")
            self.cycle += 1

    # ------------------------------------------------------------------ Device protocol
    def read(self) -> Sample:
        stale = []
        if not self.closed:
            self._drain()
            stale = [j for j in range(7) if self.cycle - self.last_seen[j] >= STALE_CYCLES]
            for j in stale:
                if not self.drive_faulted[j]:
                    self._fault(f"drive {j + 1}: no feedback for {self.cycle - self.last_seen[j]} cycles", j)
            for k in range(4):
                if self.cycle - self.sensor_seen[k] >= STALE_CYCLES and not self.sensor_bad[k]:
                    self.sensor_bad[k] = True
                    self._fault(f"sensor {k}: no frames for {self.cycle - self.sensor_seen[k]} cycles")
        if not stale:
            self.seq += 1
        # C order, as every other backend's: (A @ B.T).T is Fortran-ordered, and the loop's compiled
        # kernels compiled again for that layout in the first tick (seconds: the drives' heartbeat
        # check faulted them)
        wrenches = np.ascontiguousarray((self.calibration @ self.counts.T).T * self.scale)
        wrenches[self.sensor_bad] = np.nan
        status = self.status.copy()
        status[self.drive_faulted] |= DriveState.FAULT
        emg = np.zeros((0, 7)) if self.emg_source is None else self.emg_source.read()
        rate = 0.0 if self.emg_source is None else self.emg_source.rate_hz
        t = self.clock.now() if self.clock is not None else time.monotonic()
        return Sample(t_s=t, seq=self.seq, angle_motor_rad=self.position.copy(),
                      velocity_motor_radps=self.velocity.copy(), wrenches_in_sensor=wrenches, emg_v=emg,
                      emg_rate_hz=rate, enable=self.enable and self.fault_reason is None, drive_status=status,
                      brakes_engaged=self.brakes_reported or self.brakes_cmd)

    def write(self, torque_motor_nm) -> None:
        if self.closed:
            return
        tau = np.asarray(torque_motor_nm, dtype=float)
        if tau.shape != (7,) or not np.all(np.isfinite(tau)):
            self._fault(f"torque command {tau.tolist()} is not 7 finite numbers")
            tau = np.zeros(7)
        self.torque_cmd = np.zeros(7) if self.fault_reason else np.clip(tau, -self.rated, self.rated)
        try:
            self._cycle_out(enable=True)
        except can.CanError as e:
            self._fault(f"sending failed ({e})")

    def set_brakes(self, engaged: bool) -> None:
        self.brakes_cmd = bool(engaged) or self.fault_reason is not None

    def reset(self) -> None:
        """Clear a latched fault (a deliberate reset): the drives are walked back to enabled."""
        self.fault_reason = None
        self.drive_faulted[:] = False
        self.sensor_bad[:] = False
        self.errors.clear()

    def close(self) -> None:
        if self.closed:
            return
        if self._keeper is not None:
            self._stop_keeper()
        self.closed = True
        self.brakes_cmd = True
        self.torque_cmd[:] = 0.0
        for c, ch in enumerate(self.channels):
            try:
                for d in ch["nodes"]:
                    ch["net"].send_message(L.RPDO1_BASE + d, L.RPDO1.pack(cia402.DISABLE_VOLTAGE, 0))
                if c == self.io_channel:
                    ch["net"].send_message(L.BRAKE_ID, b"\x01")
            except Exception:
                pass
            try:
                ch["net"].disconnect()
            except Exception:
                pass

    def latency_summary(self) -> dict:
        lat = np.asarray(list(self.latency_s)[10:] or [math.nan]) * 1e6
        return {"p50_us": float(np.nanpercentile(lat, 50)), "p99_us": float(np.nanpercentile(lat, 99)),
                "max_us": float(np.nanmax(lat)), "n": int(np.sum(np.isfinite(lat)))}
