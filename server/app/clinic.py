"""The clinic server: owns the hardware loop, the recorder and the patient store, and exposes one
facade (``ClinicServer``) to the UI, the CLI and the protocol runners.

Two ways to run the loop, same code (``server.realtime.loop.LoopCore``, ticked by ``server.realtime.runners``):
- real time (``realtime=True``): the loop in its own process (``server.realtime.process``), the server
  pumping its batches into the recorder every few ms and beating the loop's heartbeat;
- simulated time (``realtime=False``, mock only): the loop ticks in-process only while a caller
  awaits ``run_for`` or ``run_until``, so tests and headless protocols run far faster than real
  time and deterministically.

Every command goes to the loop at a tick boundary; bad arguments are refused here with an
``InputError`` that names the field and its range. The server's own tasks (pump, heartbeat,
watchdog) run on asyncio; nothing here blocks the loop.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controller import model
from controller import modes as M
from controller.emg.activation import CHECK_WINDOW_S
from controller.gravity import models_for
from controller.errors import ExoError, InputError
from server.storage import recording
from server.devices.clock import SimClock
from controller.records import TICK_LAYOUT, TickLayout
from server.realtime import affinity
from server.realtime.commands import ClientLost, DeviceCall, EStop, Reset, SetMode, Tare
from server.realtime.loop import LoopConfig, LoopCore
from server.realtime.runners import SimRunner
from server.realtime.safety import FAULT_BIT
from server.storage.store import Store

UI_PERIOD_S = 1.0 / 30.0
EMG_CHECK_S = CHECK_WINDOW_S  # the raw EMG kept for the electrode check before a mode that uses it


@dataclass(frozen=True)
class ServerConfig:
    device: str = "mock"
    device_options: dict = field(default_factory=lambda: {"patient": "p01_mild"})
    realtime: bool = True
    rate_hz: float = 1000.0
    data_dir: Path = Path("var")
    gravity_params: dict | None = None  # side -> identified gravity parameters (28); None: table A.3

    @property
    def store_path(self) -> Path:
        return Path(self.data_dir) / "clinic.db"

    @property
    def recordings_dir(self) -> Path:
        return Path(self.data_dir) / "recordings"


def _lists(params_by_side: dict | None) -> dict | None:
    return None if params_by_side is None else {k: [float(x) for x in v] for k, v in params_by_side.items()}


def decode_row(row: np.ndarray, layout: TickLayout = TICK_LAYOUT) -> dict:
    """A tick row as named values (lists for vectors); the first arm's fields by their plain
    names, the others' as ``side.name``; fault bits as fault codes."""
    out = {}
    for name, width in layout.fields:
        v = row[layout.slices[name]]
        out[name] = float(v) if width == 1 else np.asarray(v).tolist()
    for i, side in enumerate(layout.sides):
        fields = layout.arm(i)
        key = "faults" if i == 0 else f"{side}.faults"
        bits = int(row[fields["faults"]])
        out[key] = [c for c, bit in FAULT_BIT.items() if bits & bit]
        if i == 0 and len(layout.sides) > 1:
            for name, sl in fields.items():
                v = row[sl]
                out[name] = out[key] if name == "faults" else (float(v) if np.ndim(v) == 0 else np.asarray(v).tolist())
    return out


SIM_DEVICES = ("mock", "mock-bilateral")  # the devices a simulated-time server runs in-process
LOOP_SILENT_S = 0.5  # no batch from a real-time loop for this long: it is dead or hung (it publishes every 10 ms)


class ClinicServer:
    def __init__(self, config: ServerConfig | None = None):
        self.config = config or ServerConfig()
        self.store: Store | None = None
        self.runner = None
        self.device = None  # the in-process (simulated) device, if any
        self.arm: model.Arm | None = None
        self.recorder: recording.Recorder | None = None
        self.session_id: int | None = None
        self.patient_id: str | None = None
        self.latest: np.ndarray | None = None
        self.status: dict = {}
        self.events: list[dict] = []  # the most recent events, for the UI
        self.listeners: list = []
        self.tick_hooks: list = []  # callables(row) on every tick row (protocol runners)
        self.mode_params: dict = {}  # per mode, the parameters last applied in this session (a protocol runs with them)
        self.patient_truth: dict | None = None
        self.layout: TickLayout = TICK_LAYOUT  # the loop's row layout (from the loop at start)
        self.record_info: dict | None = None  # the loop's layout, arms and mode names, for recordings
        self._cpus_before: set | None = None  # real time: the process's CPUs before the loop's was left to it
        self._tasks: list[asyncio.Task] = []
        self._last_ui = 0.0
        self._last_batch = time.monotonic()
        self.loop_error: str | None = None
        self.recording_error: str | None = None  # the last session's recording failed (``_recording_failed``)
        self.started = False
        self.health = {"ticks": 0, "overruns": 0}
        self._emg_recent: deque = deque()  # the last EMG_CHECK_S of raw EMG blocks
        self._emg_samples = 0  # ticks seen and ticks started a period or more late
        self.sim_speed: float | None = None  # set by ``drive``
        self.loop_choice = None  # server.app.loop_choice.LoopChoice: which loop `serve` chose and why
        self.protocol = None  # the protocol runner started in the open session (protocols.runner)

    # ------------------------------------------------------------------ life cycle
    async def start(self) -> None:
        cfg = self.config
        self.store = Store(cfg.store_path)
        cfg.recordings_dir.mkdir(parents=True, exist_ok=True)
        # the compiled kernels this process runs (the recorder's, the simulation's), loaded or
        # compiled before any loop ticks: a first call mid-session held the event loop for a
        # second and tripped the loop's server watchdog
        from controller import jit

        modules = ("server.storage.recording",) + (() if cfg.realtime else (
            "server.sim.mock", "server.realtime.safety", "server.realtime.loop"))
        took = await asyncio.to_thread(jit.warm_up, modules)
        self.kernel_warmup_s = round(sum(took.values()), 3)
        if cfg.realtime:
            from server.realtime.process import ProcessRunner

            spec = {"device": cfg.device, "options": cfg.device_options, "rate_hz": cfg.rate_hz,
                    "gravity_params": _lists(cfg.gravity_params)}
            self.runner = await asyncio.to_thread(ProcessRunner, spec)
            self._cpus_before = affinity.keep_off_cpu(self.runner.info["setup"].get("cpu"))
            self.arm = model.arm(self.runner.info["side"])
            self.patient_truth = self.runner.info.get("patient_truth")
            self.layout, self.record_info = self.runner.layout, self.runner.info["record"]
            self._last_batch = time.monotonic()  # the loop ticks from now on
            self._tasks = [asyncio.create_task(self._pump()), asyncio.create_task(self._heartbeat())]
        else:
            if cfg.device not in SIM_DEVICES:
                raise InputError("device", f"{cfg.device!r} cannot run on simulated time", " or ".join(map(repr, SIM_DEVICES)))
            clock = SimClock()
            if cfg.device == "mock-bilateral":  # both arms, one patient (issue 18)
                from server.sim.bilateral import BilateralMock

                self.device = BilateralMock(clock=clock, **cfg.device_options)
                self.arm = self.device.affected.arm
                core = LoopCore(self.device.arms, LoopConfig(rate_hz=cfg.rate_hz, affected_side=self.device.affected_side,
                                                             shoulder_width_m=self.device.shoulder_width_m),
                                gravity=models_for(self.device.arms, cfg.gravity_params))
                patient = self.device.affected.patient
            else:
                from server.sim import MockDevice

                self.device = MockDevice(clock=clock, **cfg.device_options)
                self.arm = self.device.arm
                core = LoopCore(self.arm, LoopConfig(rate_hz=cfg.rate_hz), gravity=models_for((self.arm,), cfg.gravity_params))
                patient = self.device.patient
            self.runner = SimRunner(core, self.device, clock)
            self.layout, self.record_info = core.layout, core.describe()
            self.patient_truth = patient.ground_truth() if patient else None
            self.status = core.status()
        self.started = True

    async def stop(self) -> None:
        if not self.started:
            return
        for t in self._tasks:
            t.cancel()
        if self.config.realtime:
            batches = await asyncio.to_thread(self.runner.stop)
            for b in batches:
                self._consume(*b)
        self.end_session()
        self.store.close()
        affinity.restore_cpus(self._cpus_before)
        self._cpus_before = None
        self.started = False

    async def __aenter__(self):
        await self.start()
        return self

    async def __aexit__(self, *exc):
        await self.stop()

    # ------------------------------------------------------------------ tasks
    async def _pump(self) -> None:
        """Real time: move the loop's batches into the recorder and the snapshot, every 5 ms."""
        while True:
            batches = self.runner.poll()
            for b in batches:
                self._consume(*b)
            if batches:
                self._last_batch = time.monotonic()
            elif time.monotonic() - self._last_batch > LOOP_SILENT_S:
                if self.runner.alive:
                    # alive but silent: hung. It must not wake up and command the device again;
                    # the drives' own watchdogs have put the device in its safe state meanwhile
                    self.runner.kill()
                    code = "loop_stalled"
                    self.loop_error = (f"the hardware loop stopped ticking for {LOOP_SILENT_S} s and was ended; "
                                       "the drives' watchdogs hold the device in its safe state")
                else:
                    code = "loop_dead"
                    self.loop_error = self.runner.error or "the hardware loop process has stopped"
                self.events.append({"t_s": self._t(), "kind": "fault", "code": code, "message": self.loop_error})
                self._notify(force=True)
                return
            await asyncio.sleep(0.005)

    async def _heartbeat(self) -> None:
        while True:
            self.runner.beat()
            await asyncio.sleep(0.05)

    def _record(self, rows: np.ndarray, emg: list, events: list) -> None:
        """Into the session's recording. A write that fails (a full disk, a lost drive) ends the
        recording there and stops the device: a therapy that is not recorded does not go on."""
        try:
            self.recorder.write(rows, emg, events)
        except OSError as e:
            self._recording_failed(e)

    def _recording_failed(self, e: OSError) -> None:
        rec, sid = self.recorder, self.session_id
        rec.abandon()
        self.recorder, self.session_id = None, None
        self.recording_error = (f"the recording of session {sid} failed ({e.strerror or e}): the device is stopped; "
                                f"what was recorded is kept in {rec.path} (exo-clinic recording recover); free disk "
                                "space, then start a new session")
        print(self.recording_error, flush=True)
        self.estop("recording")
        try:  # the store may be on the same full disk: then its session stays 'open', as after a crash
            self.store.close_session(sid, "recording_failed", {"ticks": rec.ticks, "protocols": self._session_protocols,
                                                               "error": str(e)})
        except Exception as store_error:  # (sqlite3 raises its own errors for a full disk)
            print(f"the store could not mark session {sid}: {store_error}", flush=True)
        self.events = (self.events + [{"t_s": self._t(), "kind": "recording_failed", "session_id": sid,
                                       "message": self.recording_error}])[-200:]
        self._notify(force=True)

    def _consume(self, rows: np.ndarray, emg: list, events: list, status: dict | None = None) -> None:
        if self.recorder is not None:
            self._record(rows, emg, events)
        self._keep_emg(emg)
        if len(rows):
            self.latest = rows[-1]
            self.health["ticks"] += len(rows)
            self.health["overruns"] += int(np.sum(rows[:, self.layout.slices["lateness_s"]] >= 1.0 / self.config.rate_hz))
            for hook in self.tick_hooks:
                for row in rows:
                    hook(row)
        if status is not None:
            self.status = status
        if events:
            self.events = (self.events + events)[-200:]
        self._notify(force=bool(events))

    def _keep_emg(self, emg: list) -> None:
        for _, block in emg:
            if len(block):
                self._emg_recent.append(np.asarray(block, dtype=float))
                self._emg_samples += len(block)
        keep = int(EMG_CHECK_S * self.emg_rate_hz())
        while self._emg_recent and self._emg_samples - len(self._emg_recent[0]) >= keep:
            self._emg_samples -= len(self._emg_recent.popleft())

    def emg_rate_hz(self) -> float:
        """The EMG's rate: its samples per tick (one block per tick) at the loop's rate."""
        return (len(self._emg_recent[-1]) if self._emg_recent else 2) * self.config.rate_hz

    def check_emg(self) -> list[dict]:
        """Section 6.1.1's electrode check on the last ``EMG_CHECK_S`` of raw EMG, channels named."""
        from controller.emg.activation import check_channels
        from server.sim.config import MUSCLES

        if self._emg_samples < int(0.5 * EMG_CHECK_S * self.emg_rate_hz()):
            raise InputError("EMG", f"has {self._emg_samples} samples in the last {EMG_CHECK_S:g} s",
                             "the EMG amplifier connected and streaming")
        raw = np.concatenate(list(self._emg_recent))
        names = list(MUSCLES) if raw.shape[1] == len(MUSCLES) else None
        return check_channels(raw, self.emg_rate_hz(), names, resting=True)  # (a patient may be at rest)

    def _notify(self, force: bool = False) -> None:
        now = time.monotonic()
        if not self.listeners or (not force and now - self._last_ui < UI_PERIOD_S):
            return
        self._last_ui = now
        snap = self.snapshot()
        for cb in list(self.listeners):
            try:
                cb(snap)
            except Exception:  # a listener's bug must not stop the server
                pass

    def _t(self) -> float:
        return float(self.latest[self.layout.slices["t_s"]]) if self.latest is not None else 0.0

    async def measure_rate(self, seconds: float) -> tuple[int, int]:
        """Real time: the ticks seen and the late ones over the next ``seconds`` (a warm-up)."""
        t0, o0 = self.health["ticks"], self.health["overruns"]
        await asyncio.sleep(seconds)
        return self.health["ticks"] - t0, self.health["overruns"] - o0

    # ------------------------------------------------------------------ simulated time
    def drive(self, speed: float = 1.0, chunk_s: float = 0.02) -> None:
        """Simulated time, served: a task advances the simulation by itself, paced to ``speed``
        times the wall clock (0: as fast as the CPU allows), so a browser can watch and act on a
        mock session. It can fall behind the wall clock (then it is slower than real time) but it
        never overruns: time is simulated. ``run_for`` and ``run_until`` then wait for it."""
        if self.config.realtime:
            raise InputError("drive", "is for simulated time", "a server with realtime=False")
        self.sim_speed = float(speed)
        self._tasks.append(asyncio.create_task(self._drive(float(speed), chunk_s)))

    async def _drive(self, speed: float, chunk_s: float) -> None:
        wall0, sim0 = time.monotonic(), self._t()
        while True:
            self._sim_chunk(chunk_s)
            if speed > 0:
                ahead = (self._t() - sim0) / speed - (time.monotonic() - wall0)
                if ahead < -1.0:  # fell behind by more than a second: do not try to catch up
                    wall0, sim0 = time.monotonic(), self._t()
                await asyncio.sleep(max(0.0, ahead))
            else:
                await asyncio.sleep(0)

    async def run_for(self, seconds: float, chunk_s: float = 0.05) -> None:
        """Simulated time: tick the loop for ``seconds`` (yielding to other tasks between
        chunks); real time, or simulated time driven by ``drive``: wait that long."""
        if self.config.realtime:
            await asyncio.sleep(seconds)
            return
        if self.sim_speed is not None:
            t_end = self._t() + seconds
            while self._t() < t_end - 1e-9:
                await asyncio.sleep(0.005)
            return
        remaining = seconds
        while remaining > 1e-9:
            step = min(chunk_s, remaining)
            self._sim_chunk(step)
            remaining -= step
            await asyncio.sleep(0)

    def _sim_chunk(self, seconds: float) -> None:
        self.runner.run(seconds)
        rows, emg, events = self.runner.drain()
        self._consume(rows, emg, events, self.runner.core.status())

    async def run_until(self, predicate, timeout_s: float, chunk_s: float = 0.01) -> bool:
        """Run (simulated) or wait (real time) until ``predicate(snapshot)``; False on timeout."""
        t_end = self._t() + timeout_s
        wall_end = time.monotonic() + timeout_s
        while True:
            if self.latest is not None and predicate(self.snapshot()):
                return True
            if (self.config.realtime and time.monotonic() > wall_end) or (not self.config.realtime and self._t() >= t_end):
                return False
            if self.config.realtime or self.sim_speed is not None:
                await asyncio.sleep(chunk_s if self.config.realtime else 0.005)
            else:
                await self.run_for(chunk_s)

    # ------------------------------------------------------------------ facade: patients and sessions
    def add_patient(self, **fields):
        return self.store.add_patient(**fields)

    def patients(self):
        return self.store.patients()

    def protocol_blocks(self, action: str) -> None:
        """One patient per session: refuse ``action`` while a protocol runs or is paused."""
        r = self.protocol
        if r is not None and r.active:
            raise InputError(action, f"is refused: protocol {r.protocol.name} is {r.state} in session {r.session_id} "
                                     f"(patient {r.patient_id})", "abort the protocol on the Protocol page first")

    def select_patient(self, patient_id: str) -> int:
        """Start a session (and its recording) for ``patient_id``; ends any session open.
        Refused while a protocol of the open session runs or is paused."""
        self.protocol_blocks("starting a session")
        patient = self.store.patient(patient_id)
        self.end_session()
        stamp = time.strftime("%Y%m%d-%H%M%S")
        folder = self.config.recordings_dir / patient.id
        path = folder / f"{stamp}-{time.time_ns() % 1_000_000:06d}.mcap"
        self.session_id = self.store.open_session(patient.id, self.config.device, str(path))
        session = {"session_id": self.session_id, "patient_id": patient.id, "side": patient.side,
                   "device": self.config.device, "device_options": self.config.device_options,
                   "rate_hz": self.config.rate_hz, "realtime": self.config.realtime,
                   "gravity_params": _lists(self.config.gravity_params),  # None: table A.3's
                   "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        extra = {"patient": patient.__dict__}
        if self.patient_truth is not None:
            extra["patient_truth"] = self.patient_truth
        emg_names = tuple(m["name"] for m in self.patient_truth["muscles"]) if self.patient_truth else ()
        try:
            self.recorder = recording.Recorder(path, self.arm, session, extra, emg_channels=emg_names,
                                               record=self._record_info())
        except OSError as e:  # a full disk or a folder that cannot be written: no session without its recording
            self.store.close_session(self.session_id, "recording_failed", {"error": str(e)})
            self.session_id = None
            raise ExoError(f"the session's recording cannot be written in {folder} ({e.strerror or e}); "
                           "free disk space or fix the folder's permissions, then start the session again") from None
        self.patient_id = patient.id
        self.recording_error = None
        self.mode_params = {}  # one patient's gains are not the next one's
        self._session_protocols = []  # the protocols run in it, in the store's summary (the Fits page finds training)
        self._record(np.zeros((0, self.layout.size)), [], [{"t_s": self._t(), "kind": "session_start",
                                                            "session_id": self.session_id, "patient_id": patient.id}])
        return self.session_id

    def end_session(self, status: str = "closed") -> None:
        if self.recorder is None:
            return
        try:
            self.recorder.event(self._t(), "session_end", session_id=self.session_id)
            self.recorder.finish()
        except OSError as e:
            self._recording_failed(e)
            return
        self.store.close_session(self.session_id, status, {"ticks": self.recorder.ticks,
                                                           "protocols": self._session_protocols})
        self.recorder = None
        self.session_id = None

    def event(self, kind: str, **data) -> None:
        """Record an event (protocol runners: trials, instructions)."""
        ev = {"t_s": self._t(), "kind": kind, **data}
        if kind == "protocol_start" and self.recorder is not None:
            self._session_protocols.append(data.get("protocol"))
        if self.recorder is not None:
            self._record(np.zeros((0, self.layout.size)), [], [ev])
        self.events = (self.events + [ev])[-200:]
        self._notify(force=True)

    def arm_placements(self) -> list[tuple]:
        """(side, Arm, its shoulder in the trunk frame) per arm of the device, for the 3D view."""
        from controller.mirror import shoulder_in_trunk_m

        sides = self.layout.sides
        if len(sides) == 1:
            return [(sides[0], self.arm, np.zeros(3))]
        arms = {a.side: a for a in getattr(self.device, "arms", ())} or {s: model.arm(s) for s in sides}
        info = getattr(self.runner, "info", None) or {}  # real time: the loop process said
        width = getattr(self.device, "shoulder_width_m", None) or info.get("shoulder_width_m") or 0.40
        return [(s, arms.get(s) or model.arm(s), shoulder_in_trunk_m(s, width)) for s in sides]

    # ------------------------------------------------------------------ facade: control
    def modes(self) -> list[dict]:
        """The modes this device can run (a two-arm mode only on a two-arm device)."""
        arms = len(self.layout.sides)
        return [m.describe() for m in M.REGISTRY.values() if arms > 1 or not m.bilateral]

    def _record_info(self) -> dict:
        if isinstance(self.runner, SimRunner):  # in-process: modes registered since the start count too
            return self.runner.core.describe()
        return self.record_info

    def mode_data(self, mode: M.Mode, given: dict | None = None) -> dict:
        """A mode's array parameters: those ``given``, else the current patient's accepted fits
        (``DataParam.source`` = "kind.key" of a fit in the store); checked."""
        values = dict(given or {})
        for d in mode.data:
            if d.name in values or not d.source:
                continue
            kind, _, key = d.source.partition(".")
            fit = self.store.accepted_fit(self.patient_id, kind) if self.patient_id else None
            if fit is not None and key in fit["params"]:
                values[d.name] = fit["params"][key]
        return mode.check_data(values)

    def set_mode(self, name: str, data: dict | None = None, **params) -> dict:
        """Switch treatment mode (bumpless); returns the checked parameters. A mode's array
        parameters (``data``) travel with the command, by default from the patient's fits."""
        mode = M.get(name)
        if mode.bilateral and len(self.layout.sides) < 2:
            raise InputError("mode", f"is {name!r}, which needs both arms", "a mode for one arm on this one-arm device")
        checked = mode.check_params(params)
        mode_data = self.mode_data(mode, data)
        if any(d.source.startswith("emg.") for d in mode.data):  # a mode driven by the EMG: its electrodes first
            bad = [c for c in self.check_emg() if not c["ok"]]
            if bad:
                raise InputError("EMG", "; ".join(f"channel {c['channel']}: {', '.join(c['problems'])}" for c in bad),
                                 f"every electrode passing the check before {name} starts")
        self.runner.send(SetMode(name, checked, mode_data))
        self.mode_params[name] = dict(checked)
        return checked

    def estop(self, source: str = "ui") -> None:
        self.runner.send(EStop(source))
        self.event("estop_command", source=source)

    def reset(self) -> None:
        self.runner.send(Reset())

    def tare(self) -> None:
        self.runner.send(Tare())

    def client_lost(self) -> None:
        self.runner.send(ClientLost())

    def device_call(self, method: str, *args) -> None:
        """Mock-only extras (``perform``, ``inject``), made in the process that owns the device."""
        self.runner.send(DeviceCall(method, args))

    def snapshot(self) -> dict:
        snap = decode_row(self.latest, self.layout) if self.latest is not None else {}
        snap.update({"status": self.status, "session_id": self.session_id, "patient_id": self.patient_id,
                     "events": self.events[-20:], "loop_error": self.loop_error,
                     "recording_error": self.recording_error,
                     "realtime": self.config.realtime, "sim_speed": self.sim_speed,
                     "loop_choice": self.loop_choice.describe() if self.loop_choice else None})
        return snap


__all__ = ["ClinicServer", "ServerConfig", "decode_row"]
