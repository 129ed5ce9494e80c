"""What the browser benchmarks share (bench/demo.py, bench/estop.py): the README's
`exo-clinic serve --mock` started in a fresh data folder with one admin account, Debian's
Chromium, and the page helpers (tests/ui/pages.py)."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENV = dict(os.environ, PYTHONPATH=ROOT)
sys.path.insert(0, ROOT)

from tests.ui.pages import choose, click, field, free_port  # noqa: E402,F401  (the page helpers, shared)


def chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        sys.exit("this benchmark needs Debian's chromium (apt-get install -y chromium)")
    return exe



@contextlib.contextmanager
def running_clinic(prefix: str, user: str, password: str, start_timeout_s: float = 300.0):
    """`serve --mock` with ``user`` (admin); yields url, port, data folder, log path, start time
    and the log's text at start; stops it and removes the folder after."""
    data = tempfile.mkdtemp(prefix=prefix)
    cli = [sys.executable, "-m", "clinic_ui.cli", "--data", data]
    subprocess.run(cli + ["therapist", "add", user, "--role", "admin", "--password-stdin"], input=password + "\n",
                   text=True, check=True, capture_output=True, env=ENV, cwd=ROOT)
    port = free_port()
    log_path = os.path.join(data, "serve.log")
    log = open(log_path, "w")
    t0 = time.monotonic()
    server = subprocess.Popen(cli + ["serve", "--mock", "--port", str(port)], stdout=log, stderr=subprocess.STDOUT,
                              env=ENV, cwd=ROOT)
    try:
        while "clinic UI on" not in open(log_path).read():
            if server.poll() is not None or time.monotonic() - t0 > start_timeout_s:
                sys.exit("the clinic did not start:\n" + open(log_path).read())
            time.sleep(0.2)
        text = open(log_path).read()
        yield {"url": f"http://127.0.0.1:{port}", "port": port, "data": data, "log_path": log_path, "t0": t0,
               "start_s": round(time.monotonic() - t0, 1),
               "loop": next((ln.split("loop: ", 1)[1] for ln in text.splitlines() if ln.startswith("loop: ")), None),
               "log": text}
    finally:
        server.send_signal(signal.SIGTERM)
        try:
            server.wait(timeout=60)
        except subprocess.TimeoutExpired:
            server.kill()
        log.close()
        shutil.rmtree(data, ignore_errors=True)








def sign_in(page, user: str, password: str) -> None:
    field(page, "Username").fill(user)
    field(page, "Password").fill(password)
    page.wait_for_timeout(300)  # the text inputs reach the server
    click(page, "Sign in")
    page.get_by_text(f"signed in as {user}").wait_for()
    # the 3D view arrives at sign-in; its first software-rendered frame holds the page for seconds
    page.evaluate("() => new Promise(done => requestAnimationFrame(() => requestAnimationFrame(done)))")


def open_session(page, patient_id: str, protocol: str) -> None:
    """On a signed-in page: add a patient, start a session with it, and choose ``protocol`` on
    the Protocol page (not started)."""
    import re

    field(page, "Patient id").fill(patient_id)
    page.wait_for_timeout(300)
    click(page, "Add patient")
    page.get_by_text(f"patient {patient_id} added").wait_for()
    click(page, "Start session with this patient")
    page.get_by_text(re.compile(rf"session \d+ started for {re.escape(patient_id)}")).wait_for()
    page.get_by_role("tab", name="Protocol").click()
    choose(page, "Protocol", protocol)
