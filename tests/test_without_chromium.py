"""Issue 17, item 6: the tests that need no browser run on a machine without Chromium; the
browser tests stop the run and say why (never a silent skip)."""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _pytest(*args, tmp_path):
    env = dict(os.environ, EXO_CHROMIUM=str(tmp_path / "no-chromium-here"))  # as if none were installed
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=300)


def test_controller_tests_run_without_chromium_and_browser_tests_say_why_they_stop(tmp_path):
    r = _pytest("tests/controller/test_emg_hill.py", tmp_path=tmp_path)
    assert r.returncode == 0 and " passed" in r.stdout, r.stdout + r.stderr
    r = _pytest("--collect-only", "tests/ui/test_clinic_ui.py", tmp_path=tmp_path)
    said = r.stdout + r.stderr
    assert r.returncode == 4 and "chromium not found" in said and "apt-get install -y chromium" in said, said
