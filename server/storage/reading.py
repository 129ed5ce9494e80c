"""Reading the session recordings ``server.storage.recording`` writes: ``read`` (every complete
record of a file, a cut-short one included), ``info`` (what a file holds) and ``recover`` (a valid
file rebuilt from what a killed writer left)."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from controller.errors import InputError
from controller.records import TICK_LAYOUT, TickLayout
from server.storage.recording import CHUNK_BYTES, RecordingError


@dataclass
class RecordingData:
    path: Path
    ticks: np.ndarray  # (n, TICK_LAYOUT.size)
    tick_times_ns: np.ndarray
    emg: np.ndarray  # (samples, channels)
    emg_message_times_ns: np.ndarray  # log time of each /exo/emg message (its first block)
    events: list
    metadata: dict
    complete: bool  # the file ended with a valid summary (not cut short)
    layout: list
    arms: tuple = ("right",)
    mode_names: tuple = ()  # the mode column's index -> name
    mode_names_inferred: bool = False  # an old file without the map: inferred from its mode events and ticks

    def __post_init__(self):
        self.tick_layout = TickLayout([tuple(f) for f in self.layout], tuple(self.arms))

    def column(self, name: str, arm: int = 0) -> np.ndarray:
        """A field's column(s): a tick field by name, or an arm's field (``q_rad``) of arm ``arm``."""
        sl = self.tick_layout.slices.get(name)
        if sl is None:
            sl = self.tick_layout.arm(arm).get(name)
        if sl is None:
            raise RecordingError(f"{self.path}: the recording has no field {name!r}")
        return self.ticks[:, sl]

    def modes(self) -> list:
        """The mode of every tick, by name (decoded with the file's own map)."""
        idx = self.column("mode").astype(int)
        names = list(self.mode_names)
        return [names[i] if 0 <= i < len(names) else f"mode#{i}" for i in idx]


MCAP_MAGIC = b"\x89MCAP0\r\n"  # the MCAP specification's file magic


def _check_magic(path: Path, field: str) -> None:
    """A file that does not start as MCAP is not a recording cut short, it is not a recording
    (random bytes were reported as a cut-short recording of 0 ticks)."""
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise InputError(field, f"{path} is empty" if not head else f"{path} is not an MCAP file "
                         "(it does not start with MCAP's magic bytes)", "the path of an .mcap recording")


def read(path: str | Path) -> RecordingData:
    """Read a whole recording back (cut-short files too: every complete record is kept)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("recording", f"{path} is not a file", "the path of an .mcap recording")
    channels, ticks, times, emg, emg_t, events, meta = {}, [], [], [], [], [], {}
    complete = False
    layout = TICK_LAYOUT.describe()
    arms, mode_names = None, None
    _check_magic(path, "recording")
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record
                    if record.topic == "/exo/tick" and "layout" in record.metadata:
                        layout = json.loads(record.metadata["layout"])
                        arms = json.loads(record.metadata["arms"]) if "arms" in record.metadata else None
                        mode_names = json.loads(record.metadata["modes"]) if "modes" in record.metadata else None
                elif isinstance(record, Message):
                    ch = channels.get(record.channel_id)
                    if ch is None:
                        continue
                    if ch.topic == "/exo/tick":
                        ticks.append(np.frombuffer(record.data, "<f8"))
                        times.append((record.log_time, len(record.data) // 8))
                    elif ch.topic == "/exo/emg":
                        emg.append(np.frombuffer(record.data, "<f4"))
                        emg_t.append(record.log_time)
                    elif ch.topic == "/exo/events":
                        events.append(json.loads(record.data))
                elif isinstance(record, Metadata):
                    meta[record.name] = dict(record.metadata)
                elif type(record).__name__ == "Footer":
                    complete = True
        except Exception:  # a cut-short file ends in a partial record: keep what came before
            complete = False
    rec_layout = TickLayout([tuple(f) for f in layout])  # the file's own layout, maybe older than ours
    width = rec_layout.size
    if any(n % width for _, n in times):
        raise RecordingError(f"{path}: a /exo/tick message is not a whole number of {width}-value rows")
    tick_arr = np.concatenate(ticks).reshape(-1, width) if ticks else np.zeros((0, width))
    # each row's log time: its message's, plus the device time since the message's first row
    if "t_s" not in rec_layout.slices:
        raise RecordingError(f"{path}: the recording's tick layout has no 't_s' field")
    rows_per_msg = np.array([n // width for _, n in times], dtype=np.int64)
    first = np.repeat(np.cumsum(rows_per_msg) - rows_per_msg, rows_per_msg)  # each row's message's first row
    t_dev = tick_arr[:, rec_layout.slices["t_s"]]
    tick_ns = np.repeat(np.array([t for t, _ in times], dtype=np.int64), rows_per_msg) + \
        np.round((t_dev - t_dev[first]) * 1e9).astype(np.int64)
    n_ch = len(json.loads(next((c.metadata.get("channels", "[]") for c in channels.values()
                                if c.topic == "/exo/emg"), "[]"))) or 7
    emg_arr = np.concatenate(emg).reshape(-1, n_ch) if emg else np.zeros((0, n_ch))
    if arms is None:  # before per-arm layouts: one arm, its side in the session's metadata
        side = meta.get("session", {}).get("side", "right")
        arms = [json.loads(side) if side.startswith('"') else side]
    rec = RecordingData(path=path, ticks=tick_arr, tick_times_ns=tick_ns, emg=emg_arr,
                        emg_message_times_ns=np.array(emg_t), events=events, metadata=meta, complete=complete,
                        layout=layout, arms=tuple(arms), mode_names=())
    inferred = mode_names is None
    names = list(mode_names) if not inferred else _infer_mode_names(rec)
    for ev in events:  # a mode registered after the session started: its event carries its index
        i = ev.get("index")
        if ev.get("kind") == "mode" and isinstance(i, int) and i >= 0:
            names += [f"mode#{k}" for k in range(len(names), i + 1)]
            names[i] = ev["mode"]
    rec.mode_names, rec.mode_names_inferred = tuple(names), inferred
    return rec


def _infer_mode_names(rec: "RecordingData") -> list:
    """A file written before the map was recorded: its writing process numbered the modes in the
    order it first ran them (across all its sessions). Each mode event names the mode the ticks
    after it carry; ticks before the first event ran the loop's initial mode, manual."""
    names: dict[int, str] = {}
    if len(rec.ticks):
        t, idx = rec.column("t_s"), rec.column("mode").astype(int)
        for ev in sorted(rec.events, key=lambda e: e.get("t_s", 0.0)):
            if ev.get("kind") == "mode":
                k = int(np.searchsorted(t, float(ev.get("t_s", 0.0)) + 1e-9))  # the first tick after it
                if k < len(t):
                    names.setdefault(int(idx[k]), ev["mode"])
        names.setdefault(int(idx[0]), "manual")
    size = max(names) + 1 if names else 0
    return [names.get(k, f"mode#{k}") for k in range(size)]


def info(path: str | Path) -> dict:
    """A summary: duration, message counts per channel, metadata, whether complete."""
    path = Path(path)
    if not path.is_file():
        raise InputError("recording", f"{path} is not a file", "the path of an .mcap recording")
    data = read(path)
    counts: dict = {}
    with open(path, "rb") as f:
        try:
            summary = make_reader(f).get_summary() if data.complete else None
        except Exception:
            summary = None
    if summary is not None and summary.statistics is not None:
        for cid, n in summary.statistics.channel_message_counts.items():
            counts[summary.channels[cid].topic] = n
    else:
        counts = {"/exo/tick": len(data.ticks), "/exo/events": len(data.events)}
    t = data.column("t_s") if len(data.ticks) else np.zeros(0)
    return {"path": str(path), "complete": data.complete, "ticks": int(len(data.ticks)),
            "duration_s": float(t[-1] - t[0]) if len(t) > 1 else 0.0, "messages": counts,
            "metadata": data.metadata, "events": len(data.events), "emg_samples": int(len(data.emg)),
            "modes": sorted({ev["mode"] for ev in data.events if ev.get("kind") == "mode"}),
            "mode_index": {str(i): name for i, name in enumerate(data.mode_names)},
            "mode_index_inferred": data.mode_names_inferred, "arms": list(data.arms),
            "layout": data.layout}


def recover(src: str | Path, dst: str | Path) -> dict:
    """Rebuild a valid, finished MCAP file from one cut short by a crash."""
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise InputError("IN", f"{src} is not a file", "the path of a (cut-short) .mcap recording")
    if dst.exists() and dst.samefile(src):
        raise InputError("OUT", "is the same file as IN", "a new path")
    _check_magic(src, "IN")
    schemas, channels, messages, metas, attachments = {}, {}, 0, [], []
    with open(src, "rb") as f, open(dst, "wb") as out:
        writer = Writer(out, chunk_size=CHUNK_BYTES, compression=CompressionType.LZ4)
        writer.start(profile="", library="exo-clinic recover")
        sid_map, cid_map = {0: 0}, {}
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema) and record.id not in sid_map:
                    sid_map[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                    schemas[record.id] = record.name
                elif isinstance(record, Channel) and record.id not in cid_map:
                    cid_map[record.id] = writer.register_channel(record.topic, record.message_encoding,
                                                                 sid_map.get(record.schema_id, 0), record.metadata)
                    channels[record.id] = record.topic
                elif isinstance(record, Message) and record.channel_id in cid_map:
                    writer.add_message(cid_map[record.channel_id], record.log_time, record.data, record.publish_time,
                                       record.sequence)
                    messages += 1
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                    metas.append(record.name)
                elif isinstance(record, Attachment):
                    writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type,
                                          record.data)
                    attachments.append(record.name)
        except Exception:
            pass  # the cut: everything complete before it has been copied
        writer.add_metadata("recovered", {"from": str(src), "at_ns": str(time.time_ns())})
        writer.finish()
    return {"in": str(src), "out": str(dst), "messages": messages, "channels": sorted(set(channels.values())),
            "metadata": metas, "attachments": attachments}
