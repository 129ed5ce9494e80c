"""Every session to one MCAP file, readable by our tools and by Foxglove.

Channels:
- ``/exo/tick`` every tick: little-endian float64 rows laid out as the writing loop's
  ``controller.records.TickLayout`` (message encoding ``exo.tick.f64``); the channel's metadata
  holds the layout, the arms and the mode index -> name map (``modes``), so that a file decodes
  with no knowledge of the process that wrote it (files from before 2026-12-21 have no map:
  ``server.storage.reading.RecordingData.mode_names`` is then inferred from their mode events). Up to
  ``TICKS_PER_MESSAGE`` consecutive ticks per message, logged at the first one's time (one
  message per tick cost more than the rest of the recording: mcap's writer is pure Python).
- ``/exo/emg``: raw EMG, float32 (samples x channels), the consecutive blocks of up to
  ``TICKS_PER_MESSAGE`` ticks per message; rate in the channel metadata.
- ``/exo/events``: JSON: mode changes, commands, faults, protocol and trial events.
- ``/joint_states`` (foxglove.JointStates), ``/tf`` (foxglove.FrameTransforms: the links at
  50 Hz, the sensor, handle and tool frames, which are fixed to their links, at 20 Hz) and ``/scene`` (foxglove.SceneUpdate: the arm as cylinders and the force
  arrows), decimated for viewing, so a recording opens in Foxglove as a moving arm.
- the URDF as an attachment, and metadata ``session`` (and ``patient_truth`` on the mock).

Small chunks (64 KiB, lz4: 10 % larger than zstd's and a quarter of its time; files written
before 2026-12-21 are zstd, which the reader takes as well) and a flush every 0.25 s of data: a writer killed mid-session loses
at most its last chunk; ``server.storage.reading.recover`` rebuilds a valid file from what is left (DESIGN.md: the
default 1 MiB chunks would leave nothing).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
from foxglove import messages as fm
from mcap.writer import CompressionType, Writer

from controller import jit
from controller import modes as M
from controller.errors import ExoError
from controller.frames import FrameSet
from controller.model import SENSOR_NAMES, Arm
from controller.records import TICK_LAYOUT, TickLayout
from controller.urdf import urdf_text

CHUNK_BYTES = 64 * 1024
FLUSH_EVERY_S = 0.25
VIEW_EVERY_S = 0.02  # joint states and transforms at 50 Hz
SCENE_EVERY_S = 0.05
TICKS_PER_MESSAGE = 50
TICK_ENCODING = "exo.tick.f64"
EMG_ENCODING = "exo.emg.f32"


class RecordingError(ExoError):
    """A recording cannot be written or read."""


class Recorder:
    """Writes one session. ``t_s`` values are device seconds; log times are wall-clock ns of
    the session's start plus the device time since the first tick."""

    def __init__(self, path: str | Path, arm: Arm, session: dict, extra_metadata: dict | None = None,
                 emg_channels: tuple = (), record: dict | None = None):
        """``record``: the loop's ``LoopCore.describe()`` (layout, arms, mode names); by default a
        one-arm layout and the mode registry's order."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.arm = arm
        record = record or {"layout": TICK_LAYOUT.describe(), "arms": [arm.side], "modes": list(M.REGISTRY)}
        self.layout = TickLayout(record["layout"], tuple(record["arms"]))
        self._frames = FrameSet(arm)
        self._tf_names = [f"link{k + 1}" for k in range(7)] + list(self._frames.c.names)
        self._quats = np.zeros((len(self._tf_names), 4))
        self._joint_names = [f"joint{k + 1}" for k in range(7)]
        self.file = open(self.path, "wb")
        self.writer = Writer(self.file, chunk_size=CHUNK_BYTES, compression=CompressionType.LZ4)
        self.writer.start(profile="", library="exo-clinic")
        self.start_ns = time.time_ns()
        self.t0: float | None = None
        self.ticks = 0
        self.last_flush = -math.inf
        self.last_view = self.last_scene = -math.inf
        self.finished = False
        w = self.writer
        self.ch_tick = w.register_channel("/exo/tick", TICK_ENCODING, 0, {
            "layout": json.dumps(self.layout.describe()), "arms": json.dumps(list(self.layout.sides)),
            "modes": json.dumps(list(record["modes"]))})
        self.ch_emg = w.register_channel("/exo/emg", EMG_ENCODING, 0, {"channels": json.dumps(list(emg_channels))})
        ev_schema = w.register_schema("exo.Event", "jsonschema", json.dumps({"type": "object"}).encode())
        self.ch_event = w.register_channel("/exo/events", "json", ev_schema)
        self.ch_joints = self._foxglove_channel("/joint_states", fm.JointStates)
        self.ch_tf = self._foxglove_channel("/tf", fm.FrameTransforms)
        self.ch_scene = self._foxglove_channel("/scene", fm.SceneUpdate)
        w.add_attachment(self.start_ns, self.start_ns, f"exo_ul7_{arm.side}.urdf", "application/xml",
                         urdf_text(arm).encode())
        w.add_metadata("session", {k: _text(v) for k, v in session.items()})
        for name, data in (extra_metadata or {}).items():
            w.add_metadata(name, {"json": json.dumps(data, default=_jsonable)})
        self.writer.flush()

    def _foxglove_channel(self, topic: str, cls) -> int:
        s = cls.get_schema()
        sid = self.writer.register_schema(s.name, s.encoding, s.data)
        return self.writer.register_channel(topic, "protobuf", sid)

    def _ns(self, t_s: float) -> int:
        if self.t0 is None:
            self.t0 = t_s
        return self.start_ns + int(round((t_s - self.t0) * 1e9))

    # ------------------------------------------------------------------ writing
    def write(self, rows: np.ndarray, emg: list, events: list) -> None:
        """Append a batch from the loop: tick rows, (t_s, block) EMG, event dicts."""
        if self.finished:
            raise RecordingError(f"{self.path}: the recording is finished; start a new session")
        w = self.writer
        sl = self.layout.slices
        rows = np.asarray(rows, "<f8").reshape(-1, self.layout.size)
        times = rows[:, sl["t_s"]].tolist()
        for start in range(0, len(rows), TICKS_PER_MESSAGE):
            part = rows[start:start + TICKS_PER_MESSAGE]
            ns = self._ns(times[start])
            w.add_message(self.ch_tick, ns, part.tobytes(), ns, self.ticks)
            self.ticks += len(part)
        for row, t in zip(rows, times):
            if t - self.last_view >= VIEW_EVERY_S:
                self.last_view = t
                self._view(row, self._ns(t))
            if t - self.last_scene >= SCENE_EVERY_S:
                self.last_scene = t
                self._scene(row, self._ns(t))
        for start in range(0, len(emg), TICKS_PER_MESSAGE):
            part = emg[start:start + TICKS_PER_MESSAGE]
            ns = self._ns(part[0][0])
            w.add_message(self.ch_emg, ns, np.concatenate([np.asarray(b, "<f4") for _, b in part]).tobytes(), ns)
        for ev in events:
            ns = self._ns(float(ev.get("t_s", self.t0 or 0.0)))
            w.add_message(self.ch_event, ns, json.dumps(ev, default=_jsonable).encode(), ns)
        last_t = float(rows[-1][sl["t_s"]]) if len(rows) else None
        if last_t is not None and last_t - self.last_flush >= FLUSH_EVERY_S:
            self.flush()
            self.last_flush = last_t

    def event(self, t_s: float, kind: str, **data) -> None:
        self.write(np.zeros((0, self.layout.size)), [], [{"t_s": t_s, "kind": kind, **data}])

    def flush(self) -> None:
        self.writer.flush()

    def abandon(self) -> None:
        """After a failed write (a full disk): close without writing more. What reached the disk
        stays, a file cut short that ``exo-clinic recording recover`` rebuilds."""
        self.finished = True
        try:
            self.file.close()  # (its unwritten buffer fails again; the descriptor is closed anyway)
        except OSError:
            pass

    def finish(self) -> None:
        if not self.finished:
            self.writer.finish()
            self.file.close()
            self.finished = True

    # ------------------------------------------------------------------ Foxglove views
    def _stamp(self, ns: int):
        return fm.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    def _view(self, row: np.ndarray, ns: int) -> None:
        """Joint states and the links' transforms (50 Hz)."""
        sl = self.layout.arm(0)
        q = row[sl["q_rad"]]
        stamp = self._stamp(ns)
        joints = fm.JointStates(timestamp=stamp, joints=[
            fm.JointState(name=name, position=p, velocity=v, effort=e) for name, p, v, e in
            zip(self._joint_names, q.tolist(), row[sl["qd_radps"]].tolist(), row[sl["tau_joint_nm"]].tolist())])
        self.writer.add_message(self.ch_joints, ns, joints.encode(), ns)
        fs = self._frames
        if np.all(np.isfinite(q)):
            fs.update(np.ascontiguousarray(q))
        self._transforms(stamp, ns, fs.links, self._tf_names[:7])

    def _transforms(self, stamp, ns: int, poses: np.ndarray, names: list) -> None:
        """One FrameTransforms message: each pose (k, 4, 4) as world -> name."""
        quats_kernel(poses, self._quats[:len(poses)])
        tfs = [fm.FrameTransform(timestamp=stamp, parent_frame_id="world", child_frame_id=child,
                                 translation=fm.Vector3(x=t[0], y=t[1], z=t[2]),
                                 rotation=fm.Quaternion(x=w[0], y=w[1], z=w[2], w=w[3]))
               for child, t, w in zip(names, poses[:, :3, 3].tolist(), self._quats[:len(poses)].tolist())]
        self.writer.add_message(self.ch_tf, ns, fm.FrameTransforms(transforms=tfs).encode(), ns)

    def _scene(self, row: np.ndarray, ns: int) -> None:
        """The arm and the sensors' forces as a scene, and the sensor frames' transforms (20 Hz;
        they are fixed to their links, so the links' 50 Hz transforms carry the motion)."""
        sl = self.layout.arm(0)
        fs = self._frames
        q = row[sl["q_rad"]]
        if np.all(np.isfinite(q)):
            fs.update(np.ascontiguousarray(q))
        stamp = self._stamp(ns)
        self._transforms(stamp, ns, fs.frames, self._tf_names[7:])
        pts = [np.zeros(3), fs.links[3, :3, 3], fs.links[4, :3, 3], fs.pose("tool")[:3, 3]]
        lines = fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=0.03, scale_invariant=False,
                                 points=[fm.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in pts],
                                 color=fm.Color(r=0.6, g=0.6, b=0.65, a=1.0))
        arrows = []
        wr = row[sl["wrench"]].reshape(4, 6)
        for k, name in enumerate(SENSOR_NAMES):
            pose = fs.pose(name)
            f_world = pose[:3, :3] @ wr[k, :3]
            n = float(np.linalg.norm(f_world))
            if n < 0.5:
                continue
            d = f_world / n
            arrows.append(fm.ArrowPrimitive(
                pose=fm.Pose(position=_p3(pose[:3, 3], fm.Vector3), orientation=_quat_from_x(d)),
                shaft_length=min(0.3, 0.005 * n), shaft_diameter=0.01, head_length=0.03, head_diameter=0.025,
                color=fm.Color(r=0.9, g=0.3, b=0.1, a=1.0)))
        entity = fm.SceneEntity(timestamp=stamp, frame_id="world", id="exo_arm", lines=[lines], arrows=arrows)
        self.writer.add_message(self.ch_scene, ns, fm.SceneUpdate(entities=[entity]).encode(), ns)


def _p3(v, cls):
    return cls(x=float(v[0]), y=float(v[1]), z=float(v[2]))


@jit.kernel
def quats_kernel(poses, out) -> None:
    """Unit quaternions (x, y, z, w) of the rotations of poses (k, 4, 4) into out (k, 4), as ``_quat``."""
    for i in range(poses.shape[0]):
        r = poses[i]
        out[i, 3] = math.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
        out[i, 0] = math.copysign(math.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
        out[i, 1] = math.copysign(math.sqrt(max(0.0, 1.0 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
        out[i, 2] = math.copysign(math.sqrt(max(0.0, 1.0 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])


def _quat(r: np.ndarray):
    w = math.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    return fm.Quaternion(x=x, y=y, z=z, w=w)


def _quat_from_x(d: np.ndarray):
    """Rotation taking +x to the unit vector d (Foxglove arrows point along +x)."""
    dx, dy, dz = float(d[0]), float(d[1]), float(d[2])
    s = math.sqrt(dy * dy + dz * dz)  # |x cross d|, with x cross d = (0, -dz, dy)
    if s < 1e-9:
        return fm.Quaternion(x=0.0, y=0.0, z=0.0 if dx > 0 else 1.0, w=1.0 if dx > 0 else 0.0)
    half = math.atan2(s, dx) / 2
    k = math.sin(half) / s
    return fm.Quaternion(x=0.0, y=-dz * k, z=dy * k, w=math.cos(half))


def _transform(stamp, parent: str, child: str, pose: np.ndarray):
    return fm.FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                             translation=_p3(pose[:3, 3], fm.Vector3), rotation=_quat(pose[:3, :3]))


def _text(v) -> str:
    return v if isinstance(v, str) else json.dumps(v, default=_jsonable)


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return str(o)


__all__ = ["Recorder", "RecordingError"]


@jit.warms
def _warm() -> None:
    quats_kernel(np.tile(np.eye(4), (2, 1, 1)), np.zeros((2, 4)))
