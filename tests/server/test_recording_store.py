"""Recordings read back complete, survive SIGKILL via recover; the store survives kills and
refuses a newer schema."""

import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from server.storage import reading, recording
from server.app.clinic import ClinicServer, ServerConfig
from server.realtime.loop import TICK_LAYOUT
from server.storage.store import SCHEMA_VERSION, Store, StoreError

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PATIENT = dict(patient_id="P-REC", side="right", height_m=1.74, mass_kg=75, upper_arm_m=0.30, forearm_m=0.27,
               device_height_m=0.86)


@pytest.fixture()
def server(tmp_path):
    import asyncio

    srv = ClinicServer(ServerConfig(realtime=False, data_dir=tmp_path, device_options={"patient": "p01_mild"}))
    asyncio.run(srv.start())
    yield srv
    asyncio.run(srv.stop())


def test_a_60_s_session_reads_back_complete(tmp_path):
    import asyncio

    async def session():
        async with ClinicServer(ServerConfig(realtime=False, data_dir=tmp_path,
                                             device_options={"patient": None})) as srv:
            srv.add_patient(**PATIENT)
            srv.select_patient("P-REC")
            srv.set_mode("gravity")
            await srv.run_for(60.0, chunk_s=0.5)
            path = srv.recorder.path
        return path

    path = asyncio.run(session())
    data = reading.read(path)
    assert data.complete
    seq, t = data.column("seq"), data.column("t_s")
    assert len(data.ticks) == 60_000
    assert np.all(np.diff(seq) == 1)  # every tick present
    assert np.all(np.diff(t) > 0) and np.all(np.diff(data.tick_times_ns) > 0)  # monotonic
    info = reading.info(path)
    assert info["ticks"] == 60_000 and info["messages"]["/exo/tick"] == 60_000 // recording.TICKS_PER_MESSAGE
    assert info["messages"]["/tf"] >= 2900 and info["messages"]["/joint_states"] >= 2900
    assert {"session", "patient"} <= set(info["metadata"])
    kinds = [e["kind"] for e in data.events]
    assert kinds[0] == "session_start" and kinds[-1] == "session_end" and "mode" in kinds


def test_recording_has_foxglove_schemas_and_the_urdf(server):
    import asyncio

    from mcap.reader import make_reader

    server.add_patient(**PATIENT)
    server.select_patient("P-REC")
    asyncio.run(server.run_for(0.2))
    path = server.recorder.path
    server.end_session()
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name for s in summary.schemas.values()}
        attachments = [a.name for a in reader.iter_attachments()]
    assert {"foxglove.JointStates", "foxglove.FrameTransforms", "foxglove.SceneUpdate"} <= schemas
    assert attachments == ["exo_ul7_right.urdf"]
    meta = reading.read(path).metadata
    assert "patient_truth" in meta  # the mock's ground truth, to score fits against


WRITER = textwrap.dedent("""
    import asyncio, sys
    from server.app.clinic import ClinicServer, ServerConfig
    async def main():
        srv = ClinicServer(ServerConfig(realtime=False, data_dir=sys.argv[1], device_options={"patient": None}))
        await srv.start()
        srv.add_patient(patient_id="P-KILL", side="right", height_m=1.7, mass_kg=70, upper_arm_m=0.3,
                        forearm_m=0.27, device_height_m=0.86)
        srv.select_patient("P-KILL")
        print("path", srv.recorder.path, flush=True)
        while True:
            await srv.run_for(0.1)
            print("t", srv.snapshot()["t_s"], flush=True)
    asyncio.run(main())
""")


def test_sigkill_mid_session_loses_at_most_the_last_second(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path)], stdout=subprocess.PIPE, text=True,
                            cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT))
    path, last_t, start = None, None, None
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("path"):
            path = line.split(maxsplit=1)[1].strip()
        elif line.startswith("t"):
            last_t = float(line.split()[1])
            start = start if start is not None else last_t
            if last_t - start >= 3.0:
                break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert path and last_t is not None
    cut = reading.read(path)
    assert not cut.complete
    out = tmp_path / "recovered.mcap"
    result = reading.recover(path, out)
    assert result["messages"] > 0
    back = reading.read(out)
    assert back.complete
    t = back.column("t_s")
    assert np.all(np.diff(back.column("seq")) == 1)
    print(f"killed after t = {last_t:.2f} s of device time; recovered up to {t[-1]:.2f} s")
    assert t[-1] >= last_t - 1.0  # all but at most the last second
    assert reading.info(out)["complete"]


KILLER = textwrap.dedent("""
    import sys
    from server.storage.store import Store
    s = Store(sys.argv[1])
    i = 0
    while True:
        pid = f"K-{i:05d}"
        s.add_patient(pid, "right", 1.7, 70, 0.3, 0.27, 0.86, notes="x" * 500)
        sid = s.open_session(pid, "mock", "/dev/null")
        s.add_fit(pid, "mouth", {"p": [0.1, 0.2, 0.3]}, 0.5, sid)
        print(pid, flush=True)
        i += 1
""")


def test_store_survives_a_kill_mid_write(tmp_path):
    db = tmp_path / "clinic.db"
    proc = subprocess.Popen([sys.executable, "-c", KILLER, str(db)], stdout=subprocess.PIPE, text=True, cwd=ROOT,
                            env=dict(os.environ, PYTHONPATH=ROOT))
    committed = []
    while len(committed) < 40:
        committed.append(proc.stdout.readline().strip())
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    store = Store(db)  # runs the integrity check
    ids = {p.id for p in store.patients()}
    assert set(committed) <= ids
    for pid in committed:
        assert store.fits(pid, "mouth")[0]["params"] == {"p": [0.1, 0.2, 0.3]}


def test_store_refuses_a_newer_schema_and_a_damaged_file(tmp_path):
    db = tmp_path / "clinic.db"
    Store(db).close()
    con = sqlite3.connect(db)
    con.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    con.close()
    with pytest.raises(StoreError, match=f"schema version {SCHEMA_VERSION + 1}, newer.*update exo-clinic"):
        Store(db)
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"this is not a database" * 100)
    with pytest.raises(StoreError, match="not a database"):
        Store(junk)


def test_store_migrates_an_old_schema(tmp_path):
    db = tmp_path / "old.db"
    con = sqlite3.connect(db)
    from server.storage.store import MIGRATIONS

    con.executescript(MIGRATIONS[1] + "; PRAGMA user_version = 1;")
    con.execute("INSERT INTO patients VALUES ('OLD-1', 'left', 1.6, 60, 0.28, 0.25, 0.8, '', 0)")
    con.commit()
    con.close()
    store = Store(db)
    assert store.version == SCHEMA_VERSION
    assert store.patient("OLD-1").side == "left"
    store.add_therapist("sam", "a long enough password")
    assert store.verify_therapist("sam", "a long enough password") == "therapist"


def test_store_validates_input(tmp_path):
    from controller.errors import InputError

    store = Store(tmp_path / "v.db")
    with pytest.raises(InputError, match="patient id.*pseudonym"):
        store.add_patient("Jane Doe", "right", 1.7, 70, 0.3, 0.27, 0.86)
    with pytest.raises(InputError, match="height_m.*1 .. 2.3 m"):
        store.add_patient("P-2", "right", 17.0, 70, 0.3, 0.27, 0.86)
    store.add_patient("P-2", "right", 1.7, 70, 0.3, 0.27, 0.86)
    with pytest.raises(InputError, match="already exists"):
        store.add_patient("P-2", "left", 1.7, 70, 0.3, 0.27, 0.86)
    store.add_therapist("sam", "a long enough password")
    for i in range(8):  # a stranger's wrong attempts never lock the account (issue 17, item 4)
        assert store.verify_therapist("sam", "wrong") is None
    assert store.verify_therapist("sam", "a long enough password") == "therapist"


def test_sign_in_fields_are_bounded_before_anything_is_stored_and_the_audit_is_bounded(tmp_path, monkeypatch):
    """Issue 17, item 4: three 1 MB usernames grew the store from 0.15 to 8 MB; a 1 MB password
    would also run the KDF over it. Both are refused before the store or the KDF sees them, and
    the store's audit of sign-ins keeps a bounded number of rows."""
    from controller.errors import InputError
    from server.storage import store as S

    path = tmp_path / "s.db"
    store = Store(path)
    store.add_therapist("sam", "a long enough password")
    size = path.stat().st_size
    for name in ("x" * 1_000_000, "Sam", "", "a"):
        with pytest.raises(InputError) as e:
            store.verify_therapist(name, "wrong")
        assert e.value.field == "username"
    with pytest.raises(InputError) as e:
        store.verify_therapist("sam", "p" * 1_000_000)
    assert e.value.field == "password"
    assert store.db.execute("SELECT COUNT(*) FROM sign_in_attempts").fetchone()[0] == 0
    assert path.stat().st_size <= size + 8192
    monkeypatch.setattr(S, "SIGN_IN_AUDIT_ROWS", 3)
    for k in range(8):
        store.verify_therapist(f"nobody{k}", "wrong")
    rows = [r[0] for r in store.db.execute("SELECT username FROM sign_in_attempts ORDER BY rowid")]
    assert rows == ["nobody5", "nobody6", "nobody7"]  # the newest kept
    assert store.verify_therapist("sam", "a long enough password") == "therapist"


def test_tick_layout_is_recorded_in_the_channel(server):
    import asyncio

    server.add_patient(**PATIENT)
    server.select_patient("P-REC")
    asyncio.run(server.run_for(0.05))
    path = server.recorder.path
    server.end_session()
    assert reading.read(path).layout == TICK_LAYOUT.describe()


def test_a_store_locked_by_another_program_is_said_and_nothing_is_written(tmp_path):
    """Issue 17, item 3: another program holding the store's write lock made `patient add` fail
    after 10 s with "an unexpected OperationalError"; it is a StoreError saying what to do, and
    the store is unchanged once the lock is gone."""
    import sqlite3

    from server.storage.store import StoreError

    path = tmp_path / "locked.db"
    store = Store(path)
    other = sqlite3.connect(path, isolation_level=None)
    other.execute("BEGIN EXCLUSIVE")
    store.db.execute("PRAGMA busy_timeout = 200")  # (the store waits 10 s by default)
    try:
        with pytest.raises(StoreError, match="locked by another program.*nothing was written"):
            store.add_patient("P-LOCK", "right", 1.7, 70, 0.3, 0.27, 0.86)
    finally:
        other.execute("ROLLBACK")
        other.close()
    assert store.patients() == []
    store.add_patient("P-LOCK", "right", 1.7, 70, 0.3, 0.27, 0.86)  # the lock gone: it works
    assert [p.id for p in store.patients()] == ["P-LOCK"]
