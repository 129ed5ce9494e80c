"""Segmentation and data-quality reporting from real MCAP files written by the recorder: a
recording cut short, one with a missing stream and a trial with no release are reported, never
dropped or invented."""

import numpy as np
import pytest

from controller import model
from controller.records import TICK_LAYOUT
from protocols import metrics, report
from server.storage import reading, recording

SL = TICK_LAYOUT.slices
ARM = model.arm("right")


def _rows(t0, t1, enable_windows, moving=True):
    t = np.arange(t0, t1, 0.001)
    rows = np.zeros((len(t), TICK_LAYOUT.size))
    rows[:, SL["t_s"]] = t
    rows[:, SL["seq"]] = np.round(t * 1000)
    if moving:
        rows[:, SL["q_rad"]] = np.radians([20.0, 10.0, 0.0, 40.0, 0.0, 0.0, 0.0])
        rows[:, SL["q_rad"].start + 3] += 0.3 * np.sin(t)
    for a, b in enable_windows:
        rows[(t >= a) & (t < b), SL["enable"]] = 1.0
    return rows


def _write(path, rows, events, emg=True, finish=True, chunk=5000):
    rec = recording.Recorder(path, ARM, {"session_id": 7, "patient_id": "P-T", "side": "right", "device": "mock"},
                             emg_channels=("biceps",) * 7)
    ev = list(events)
    for i in range(0, len(rows), chunk):
        part = rows[i:i + chunk]
        t_end = part[-1, SL["t_s"]]
        now = [e for e in ev if e["t_s"] <= t_end]
        ev = [e for e in ev if e["t_s"] > t_end]
        blocks = [(float(part[0, SL["t_s"]]), np.zeros((len(part), 7), np.float32))] if emg else []
        rec.write(part, blocks, now)
    if finish:
        rec.finish()
    else:
        rec.flush()
        rec.file.close()
    return path


def _events():
    return [{"t_s": 0.0, "kind": "protocol_start", "protocol": "synthetic", "seed": 5},
            {"t_s": 0.0, "kind": "mode", "mode": "manual"},
            {"t_s": 0.5, "kind": "trial_start", "mode": "manual", "target": "1", "repetition": 0},
            {"t_s": 4.5, "kind": "trial_start", "mode": "manual", "target": "2", "repetition": 0}]


def test_complete_and_unreleased_trials_are_told_apart(tmp_path):
    rows = _rows(0.0, 8.0, [(1.0, 3.5), (5.0, 9.0)])  # the second press is never released
    a = metrics.analyse(reading.read(_write(tmp_path / "s.mcap", rows, _events())))
    assert [(t.target, t.status) for t in a.trials] == [("1", "complete"), ("2", "no_release")]
    assert a.trials[0].duration_s == pytest.approx(2.5, abs=1e-9)
    assert a.trials[1].duration_s is None
    assert any("never released" in i and "target 2" in i for i in a.issues)
    s = report.summarise(a)
    assert s["modes"]["manual"]["trials"] == 2 and s["modes"]["manual"]["complete"] == 1
    assert s["modes"]["manual"]["metrics"]["duration_s"]["n"] == 1  # not invented for trial 2


def test_a_recording_cut_short_is_reported(tmp_path):
    rows = _rows(0.0, 8.0, [(1.0, 3.5), (5.0, 7.0)])
    full = _write(tmp_path / "full.mcap", rows, _events())
    cut = tmp_path / "cut.mcap"
    size = full.stat().st_size
    with open(full, "rb") as f, open(cut, "wb") as g:
        g.write(f.read(int(size * 0.6)))  # as a crash would leave it
    rec = reading.read(cut)
    assert not rec.complete and 0 < len(rec.ticks) < len(rows)
    a = metrics.analyse(rec)
    assert any("cut short" in i for i in a.issues)
    assert all(t.status in ("complete", "no_release") for t in a.trials)
    html = report.session_html(a, report.summarise(a))
    assert "cut short" in html


def test_missing_streams_are_reported(tmp_path):
    rows = _rows(0.0, 4.0, [(1.0, 3.0)])
    a = metrics.analyse(reading.read(_write(tmp_path / "noemg.mcap", rows, [], emg=False)))
    assert any("EMG stream is missing" in i for i in a.issues)
    assert any("event stream is missing" in i for i in a.issues)
    assert [t.status for t in a.trials] == ["complete"] and a.trials[0].target == "?"  # kept, unlabelled
    empty = metrics.analyse(reading.read(_write(tmp_path / "noticks.mcap", rows[:0], _events())))
    assert empty.trials == [] and any("tick stream is missing" in i for i in empty.issues)


def test_a_trial_never_pressed_is_reported(tmp_path):
    ev = _events() + [{"t_s": 7.0, "kind": "trial_end", "mode": "manual", "target": "3", "status": "no_press"}]
    a = metrics.analyse(reading.read(_write(tmp_path / "np.mcap", _rows(0.0, 8.0, [(1.0, 3.5)]), ev)))
    assert any("never pressed" in i and "target 3" in i for i in a.issues)
