"""The mock device exposed as CAN nodes, for end-to-end tests of the driver on python-can's
virtual bus (or on vcan where a kernel has one): seven CiA 402 drives as canopen ``LocalNode``s
(their object dictionaries answer the driver's SDO configuration: PDO mappings, mode of
operation, home offsets), the four force/torque sensors and the I/O node as frame producers.

Each SYNC on the first channel steps a simulated-time mock one cycle (SYNCs on the other channels
of the same cycle use that step); a ``RemoteMockDevice`` (the mock in its own process, in real
time, as a real device evolves by itself) is only read and commanded. The drives report positions in encoder counts from an
arbitrary encoder zero plus the home offset the master wrote (CiA 402: position actual =
internal position + home offset), so a driver that does not configure the home offsets reads
wrong angles. The drives watch the master's heartbeat as configured over SDO (0x1016, 0x6007)
and the I/O node brakes when the master falls silent. Faults for tests: ``drive_fault`` (state
FAULT and an EMCY), ``silence`` (a drive stops answering SYNC), ``send`` (any raw frame).
"""

from __future__ import annotations

import struct
import threading
import time

import can
import canopen
import numpy as np
from canopen import objectdictionary as odm

from server.devices.can import cia402
from server.devices.can import layout as L


def drive_od(node_id: int, rated_torque_mnm: int) -> canopen.ObjectDictionary:
    """The object dictionary of one emulated drive: the CiA 301/402 objects the driver uses."""
    od = canopen.ObjectDictionary()
    od.node_id = node_id

    def var(name, index, sub, dtype, default=0, parent=None):
        v = odm.ODVariable(name, index, sub)
        v.data_type, v.access_type, v.default = dtype, "rw", default
        (parent.add_member if parent is not None else od.add_object)(v)
        return v

    var("Device type", 0x1000, 0, odm.UNSIGNED32, 0x00020192)
    for base, name, n in ((0x1600, "RPDO", 1), (0x1A00, "TPDO", 2)):
        for k in range(n):
            rec = odm.ODRecord(f"{name}{k + 1} mapping", base + k)
            var("Number of entries", base + k, 0, odm.UNSIGNED8, 0, rec)
            for s in range(1, 5):
                var(f"Entry {s}", base + k, s, odm.UNSIGNED32, 0, rec)
            od.add_object(rec)
    for base, name, n, cob in ((0x1400, "RPDO", 1, L.RPDO1_BASE), (0x1800, "TPDO", 2, L.TPDO1_BASE)):
        for k in range(n):
            rec = odm.ODRecord(f"{name}{k + 1} communication", base + k)
            var("Highest sub-index", base + k, 0, odm.UNSIGNED8, 2, rec)
            var("COB-ID", base + k, 1, odm.UNSIGNED32, cob + 0x100 * k + node_id, rec)
            var("Transmission type", base + k, 2, odm.UNSIGNED8, 255, rec)
            od.add_object(rec)
    var("Controlword", L.CONTROLWORD, 0, odm.UNSIGNED16)
    var("Statusword", L.STATUSWORD, 0, odm.UNSIGNED16)
    var("Modes of operation", L.MODES_OF_OPERATION, 0, odm.INTEGER8)
    var("Modes of operation display", L.MODES_DISPLAY, 0, odm.INTEGER8)
    var("Position actual value", L.POSITION_ACTUAL, 0, odm.INTEGER32)
    var("Velocity actual value", L.VELOCITY_ACTUAL, 0, odm.INTEGER32)
    var("Target torque", L.TARGET_TORQUE, 0, odm.INTEGER16)
    var("Max torque", L.MAX_TORQUE, 0, odm.UNSIGNED16, 1000)
    var("Motor rated torque", L.MOTOR_RATED_TORQUE, 0, odm.UNSIGNED32, rated_torque_mnm)
    var("Torque actual value", L.TORQUE_ACTUAL, 0, odm.INTEGER16)
    var("Home offset", L.HOME_OFFSET, 0, odm.INTEGER32)
    hb = odm.ODArray("Consumer heartbeat time", L.CONSUMER_HEARTBEAT_TIME)
    var("Number of entries", L.CONSUMER_HEARTBEAT_TIME, 0, odm.UNSIGNED8, 1, hb)
    var("Consumer 1", L.CONSUMER_HEARTBEAT_TIME, 1, odm.UNSIGNED32, 0, hb)
    od.add_object(hb)
    var("Abort connection option code", L.ABORT_CONNECTION_OPTION, 0, odm.INTEGER16, 0)
    return od


class _Drive:
    def __init__(self, node: canopen.LocalNode, joint: int):
        self.node, self.joint = node, joint
        self.sm = cia402.DriveStateMachine()
        self.target_permille = 0
        self.silent = False
        self.cache: dict = {}  # PDO mappings and home offset as configured; cleared on any SDO write
        self.master_lost = False  # its reaction to a lost master has fired (until it is re-armed)
        node.add_write_callback(lambda **kw: self.cache.clear())

    def u(self, index, sub=0, fmt="<I"):
        return struct.unpack(fmt, self.node.get_data(index, sub)[: struct.calcsize(fmt)])[0]


class EmulatedExo:
    """``mock``: a ``MockDevice`` on a ``SimClock``. ``channels``: the driver's channel
    configuration (the same dicts). ``encoder_zero_counts``: where each encoder reads zero, in
    counts from the joint's zero; the matching home offset is its negative."""

    def __init__(self, mock, channels: list[dict], rate_hz: float, counts_per_rad: float, rated_torque_nm,
                 encoder_zero_counts, sensor_scale=(0.01, 0.01, 0.01, 0.0005, 0.0005, 0.0005), calibration=None):
        self.mock, self.period = mock, 1.0 / float(rate_hz)
        self.counts_per_rad = float(counts_per_rad)
        self.rated = np.asarray(rated_torque_nm, dtype=float)
        self.encoder_zero = np.asarray(encoder_zero_counts, dtype=np.int64)
        self.to_counts = np.linalg.inv(np.asarray(calibration if calibration is not None else np.eye(6), float)) / \
            np.asarray(sensor_scale, float)[:, None]
        self.lock = threading.Lock()
        self.networks, self.drives, self.sync_counts = [], {}, []
        self.steps = 0
        self.brakes = True
        self.sample = None
        self.sensor_seq = 0
        self.io_seq = 0
        self.sensor_channel = None
        self.io_channel = None
        for c, ch in enumerate(channels):
            kwargs = {"port": int(ch["port"])} if "port" in ch else {}
            bus = can.Bus(interface=ch.get("interface", "virtual"), channel=ch["channel"],
                          fd=bool(ch.get("fd", False)), receive_own_messages=False, **kwargs)
            net = canopen.Network(bus)
            net.NOTIFIER_CYCLE = 0.02  # closing waits one notifier cycle per channel (1 s by default)
            for node_id in ch.get("drives", []):
                node = canopen.LocalNode(node_id, drive_od(node_id, int(self.rated[node_id - 1] * 1000)))
                net.add_node(node)
                self.drives[node_id] = _Drive(node, node_id - 1)
                net.subscribe(L.RPDO1_BASE + node_id, self._on_rpdo)
            if ch.get("sensors"):
                self.sensor_channel = c
            if ch.get("io"):
                self.io_channel = c
                net.subscribe(L.BRAKE_ID, self._on_brake)
            net.subscribe(L.SYNC_ID, lambda cob, data, ts, c=c: self._on_sync(c))
            net.subscribe(L.HEARTBEAT_BASE + L.MASTER_NODE_ID, lambda cob, data, ts, c=c: self._on_master(c))
            net.connect()
            self.networks.append(net)
            self.sync_counts.append(0)
        self.master_seen = [None] * len(self.networks)  # time.monotonic of the master's last heartbeat
        self._closing = threading.Event()
        self._watch = threading.Thread(target=self._watch_master, name="emulated-heartbeat-consumers", daemon=True)
        self._watch.start()

    # ------------------------------------------------------------------ frames in
    def _on_rpdo(self, cob_id: int, data: bytearray, ts: float) -> None:
        d = self.drives.get(cob_id - L.RPDO1_BASE)
        if d is None or len(data) < L.RPDO1.size:
            return
        cw, torque = L.RPDO1.unpack(bytes(data[: L.RPDO1.size]))
        d.sm.command(cw)
        d.target_permille = torque

    def _on_master(self, c: int) -> None:
        self.master_seen[c] = time.monotonic()
        for d in self.drives.values():
            if d.node.network is self.networks[c]:
                d.master_lost = False  # heard again: the next loss fires again

    def _watch_master(self) -> None:
        """The drives' heartbeat consumers and the I/O node's watch on the master (wall time, as in
        the drives' firmware): monitoring starts with the first heartbeat; a miss for the
        configured time runs 0x6007's reaction (FAULT and EMCY 0x8130), and the I/O node engages
        the brakes."""
        while not self._closing.wait(0.005):
            now = time.monotonic()
            with self.lock:
                for c, seen in enumerate(self.master_seen):
                    if seen is None:
                        continue
                    for node_id, d in self.drives.items():
                        if d.node.network is not self.networks[c] or d.master_lost:
                            continue
                        consumer = d.u(L.CONSUMER_HEARTBEAT_TIME, 1)
                        if consumer >> 16 != L.MASTER_NODE_ID or (consumer & 0xFFFF) == 0:
                            continue  # not configured to watch us
                        if now - seen > (consumer & 0xFFFF) / 1000.0:
                            d.master_lost = True
                            self._master_lost(c, node_id, d)
                    if c == self.io_channel and now - seen > L.MASTER_LOST_AFTER_MS / 1000.0:
                        self.brakes = True
                        self.mock.set_brakes(True)

    def _master_lost(self, c: int, node_id: int, d: _Drive) -> None:
        """0x6007's reaction: 0 none; any other value is modelled as 1, the one the driver
        configures (FAULT, power stage off, EMCY)."""
        if d.u(L.ABORT_CONNECTION_OPTION, 0, "<h") == 0:
            return
        d.sm.fault()
        d.target_permille = 0
        self.networks[c].send_message(L.EMCY_BASE + node_id, L.EMCY.pack(L.EMCY_HEARTBEAT_LOST, 0x11, b"\0" * 5))

    def _on_brake(self, cob_id, data, ts) -> None:
        if len(data) >= 1:
            self.brakes = bool(data[0])

    def _on_sync(self, c: int) -> None:
        with self.lock:
            self.sync_counts[c] += 1
            while self.steps < self.sync_counts[c]:
                self._step()
            sample = self.sample
        net = self.networks[c]
        for node_id, d in self.drives.items():
            if d.node.network is not net or d.silent or d.node.nmt.state != "OPERATIONAL":
                continue
            self._send_drive(net, d, sample)
        if c == self.sensor_channel:
            self._send_sensors(net, sample)
        if c == self.io_channel:
            self.io_seq = (self.io_seq + 1) & 0xFF
            net.send_message(L.SWITCH_ID, L.SWITCH.pack(int(sample.enable), int(sample.brakes_engaged), self.io_seq))

    # ------------------------------------------------------------------ the simulated device
    def _step(self) -> None:
        tau = np.zeros(7)
        for d in self.drives.values():
            if d.sm.enabled:
                tau[d.joint] = d.target_permille / 1000.0 * self.rated[d.joint]
        self.mock.write(tau)
        self.mock.set_brakes(self.brakes)
        clock = self.mock.__dict__.get("clock")
        if clock is not None and hasattr(clock, "advance"):  # a mock on simulated time: one cycle
            clock.advance(self.period)
        self.sample = self.mock.read()  # (a RemoteMockDevice runs in real time by itself)
        self.steps += 1

    def _send_drive(self, net, d: _Drive, sample) -> None:
        j = d.joint
        if not d.cache:
            d.cache["home"] = struct.unpack("<i", d.node.get_data(L.HOME_OFFSET, 0)[:4])[0]
            d.cache["maps"] = [self._mapping(d, 0x1A00 + k) for k in range(2)]
        home = d.cache["home"]
        internal = int(round(sample.angle_motor_rad[j] * self.counts_per_rad)) + int(self.encoder_zero[j])
        position = internal + home
        velocity = int(round(sample.velocity_motor_radps[j] * self.counts_per_rad))
        torque = d.target_permille if d.sm.enabled else 0
        values = {L.STATUSWORD: d.sm.statusword, L.POSITION_ACTUAL: position, L.VELOCITY_ACTUAL: velocity,
                  L.TORQUE_ACTUAL: torque}
        for k, base in enumerate((L.TPDO1_BASE, L.TPDO2_BASE)):
            mapping = d.cache["maps"][k]
            if not mapping:
                continue
            packer = d.cache.setdefault(("packer", k), struct.Struct("<" + "".join(
                {8: "b", 16: "H" if idx == L.STATUSWORD else "h", 32: "i"}[bits] for idx, bits in mapping)))
            net.send_message(base + d.node.id, packer.pack(*(values.get(idx, 0) for idx, _ in mapping)))

    @staticmethod
    def _mapping(d: _Drive, index: int) -> list:
        n = d.u(index, 0, "<B")
        out = []
        for s in range(1, n + 1):
            e = d.u(index, s)
            out.append((e >> 16, e & 0xFF))
        return out

    def _send_sensors(self, net, sample) -> None:
        self.sensor_seq = (self.sensor_seq + 1) & 0xFF
        counts = sample.wrenches_in_sensor @ self.to_counts.T  # (4, 6)
        finite = np.isfinite(counts)
        ints = np.where(finite, np.clip(np.rint(np.where(finite, counts, 0.0)), -L.SATURATED, L.SATURATED),
                        L.NO_VALUE).astype(int).tolist()
        for k in range(4):
            net.send_message(L.FORCE_BASE + k, L.SENSOR.pack(*ints[k][:3], self.sensor_seq, 0))
            net.send_message(L.TORQUE_BASE + k, L.SENSOR.pack(*ints[k][3:], self.sensor_seq, 0))

    # ------------------------------------------------------------------ faults, for tests
    def drive_fault(self, node_id: int, code: int = 0x3210) -> None:
        """The drive faults (here: DC-link overvoltage) and sends its EMCY."""
        d = self.drives[node_id]
        d.sm.fault()
        d.node.network.send_message(L.EMCY_BASE + node_id, L.EMCY.pack(code, 0x05, b"\0" * 5))

    def silence(self, node_id: int, silent: bool = True) -> None:
        self.drives[node_id].silent = silent

    def send(self, channel: int, cob_id: int, data: bytes) -> None:
        self.networks[channel].send_message(cob_id, data)

    def close(self) -> None:
        self._closing.set()
        self._watch.join(1.0)
        for net in self.networks:
            net.disconnect()


