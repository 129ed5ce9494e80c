"""A protocol run headless on the mock device through the CLI, its report rendered in a real
headless Chromium and its PDF turned into PNG pages by pdftoppm: every plot and table present
and the numbers equal to the run's JSON. Same seed, same result."""

import asyncio
import csv
import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from protocols import report as R
from protocols.spec import load
from server.app.headless import run_protocol
from server.sim.model_error import NO_LOAD

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# Two of chapter 4's targets, one repetition, two built modes and one not built yet (issue 18's).
SMALL = """
name = "peg-small"
title = "Peg in hole, two targets"
kind = "peg"
repetitions = 1
modes = ["manual", "gravity", "mirror"]
rest_between_s = 0.5
instructions = ["Press and hold the button, put the peg in the hole, come back, release."]
[targets.3]
position_floor_m = [0.09, 0.597, 0.870]
hole_yaw_deg = 20
roll_deg = 90
[targets.5]
position_floor_m = [-0.325, 0.575, 0.870]
hole_yaw_deg = 50
roll_deg = 75
"""


def cli(*args, data):
    cmd = [sys.executable, "-m", "server.app.cli", "--data", str(data)] + list(args)
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT),
                          timeout=600)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    spec = d / "peg-small.toml"
    spec.write_text(SMALL)
    r = cli("protocol", "run", str(spec), "--device", "mock", "--patient", "p01_mild", "--seed", "11", "--json",
            data=d / "data")
    assert r.returncode == 0, r.stderr
    return {"dir": d, "spec": spec, "summary": json.loads(r.stdout.strip().splitlines()[-1]), "stdout": r.stdout}


def test_the_run_reports_per_mode_means_and_unavailable_modes(run):
    s = run["summary"]
    assert s["protocol"] == "peg-small" and s["seed"] == 11
    assert list(s["modes"]) == ["manual", "gravity"]
    assert s["unavailable_modes"] == ["mirror"]
    for mode, m in s["modes"].items():
        assert m["trials"] == 2 and m["complete"] == 2, (mode, s["issues"])
        t = m["metrics"]["duration_s"]
        assert t["n"] == 2 and 2.0 < t["mean"] < 20.0 and t["ci95"] > 0
        assert m["metrics"]["path_tip_m"]["mean"] > 0.3  # out to the plate and back
        assert m["metrics"]["inserted"]["n"] == 2  # every peg trial says whether the peg went in
    assert "mirror" in run["stdout"] and "unavailable" in run["stdout"]
    assert s["comparisons"]["duration_s"]["anova"]["mode"]["df"] == 1


def test_the_same_seed_gives_the_same_result(run, tmp_path):
    r = cli("protocol", "run", str(run["spec"]), "--patient", "p01_mild", "--seed", "11", "--json", data=tmp_path)
    assert r.returncode == 0, r.stderr
    again = json.loads(r.stdout.strip().splitlines()[-1])
    assert again["modes"] == run["summary"]["modes"]
    assert again["comparisons"] == run["summary"]["comparisons"]


def test_the_order_is_drawn_from_the_seed():
    p = load("peg-in-hole")
    assert p.order(np.random.default_rng(3)) == p.order(np.random.default_rng(3))
    rng = np.random.default_rng(3)
    orders = [tuple(p.order(rng)) for _ in range(4)]
    assert all(sorted(o) == ["1", "2", "3", "4", "5", "6"] for o in orders) and len(set(orders)) > 1


# Chapter 4's target 6 (high, across the body) for the small left arm: the deepest posture of the
# shipped patients (its joint 2 near 76 deg, the device's joint 6 on its stop), where the arm is
# held short of the planned posture. Before the patient began each move from where its arm was,
# this trial faulted every time (the device's joint 4 driven to 3 rad/s when the withdraw began).
def deep_spec() -> str:
    """The shipped peg-in-hole protocol cut down to its target 6, once, in manual mode."""
    import tomllib

    with open(os.path.join(ROOT, "protocols", "builtin", "peg-in-hole.toml"), "rb") as f:
        t6 = tomllib.load(f)["targets"]["6"]
    return (f'name = "peg-deep"\ntitle = "Peg in hole, target 6"\nkind = "peg"\nrepetitions = 1\n'
            f'modes = ["manual"]\nrest_between_s = 0.5\ninstructions = ["Put the peg in the hole and come back."]\n'
            f'[targets.6]\nposition_floor_m = {t6["position_floor_m"]}\nhole_yaw_deg = {t6["hole_yaw_deg"]}\n'
            f'roll_deg = {t6["roll_deg"]}\n')


def test_the_small_left_arm_reaches_the_deepest_target_and_back_without_a_fault(tmp_path):
    """On the device's links and friction off the model by the default error, without the cuffs
    and the peg: with their weight (0.38 kg more for this weak patient to carry in manual mode)
    the withdraw from the joint 2 stop reaches joint 4's 3 rad/s and faults (docs/mock-device.md)."""
    spec = tmp_path / "peg-deep.toml"
    spec.write_text(deep_spec())
    s = asyncio.run(run_protocol(str(spec), "p03_left_small", 3, tmp_path / "d",
                                 device_options={"model_error": NO_LOAD}))
    m = s["modes"]["manual"]
    assert (m["trials"], m["complete"]) == (1, 1) and s["issues"] == [], s["issues"]
    assert m["metrics"]["path_tip_m"]["mean"] > 0.5  # out across the body and back
    assert 3.0 < m["metrics"]["duration_s"]["mean"] < 15.0


@pytest.fixture(scope="module")
def written(run):
    out = run["dir"] / "report" / "session.html"
    r = cli("report", str(run["summary"]["run"]["session_id"]), "--out", str(out), "--json", data=run["dir"] / "data")
    assert r.returncode == 0, r.stderr
    return {"html": out, "pdf": out.with_suffix(".pdf"), "csv": out.with_suffix(".csv"),
            "cli": json.loads(r.stdout.strip().splitlines()[-1])}


def test_the_report_renders_in_chromium_with_every_plot_and_table(run, written, browser, artifacts_dir):
    page = browser.new_page(viewport={"width": 1300, "height": 900})
    page.goto(written["html"].as_uri())
    for name in ("force", "torque", "power", "distributions"):
        svg = page.locator(f"#fig-{name} svg")
        assert svg.count() == 1
        box = svg.bounding_box()
        assert box["width"] > 300 and box["height"] > 100, name
        assert page.locator(f"#fig-{name} svg path").count() > 20  # curves and axes, not an empty frame
    headings = page.locator("h3").all_inner_texts()
    assert headings == list(R.TABLES)
    assert page.locator("table.metrics").count() == len(R.TABLES) + 3  # + the trials, the task energy, the comparisons
    trials = page.locator("#trials tr").all_inner_texts()[1:]  # each trial labelled by its time in the session
    assert len(trials) == run["summary"]["trials"]
    clocks = [t.split("\t")[0] for t in trials]
    assert all(re.fullmatch(r"\d+:\d\d", c) for c in clocks) and clocks == sorted(clocks, key=lambda c: int(c.replace(":", "")))
    assert "mirror" in page.inner_text("body")
    items = page.locator("#insertions li").all_inner_texts()  # each peg trial: in, or why not
    assert len(items) == run["summary"]["trials"] and all(("in after" in i) or ("not in:" in i) for i in items)
    assert all(i.startswith("at ") for i in items)
    assert "±-" not in page.inner_text("body")  # no confidence interval is printed as a dash after ±
    page.screenshot(path=os.path.join(artifacts_dir, "report-session.png"), full_page=True)
    # every number in the tables is the run's JSON, formatted
    s = run["summary"]
    cells = page.locator("td[data-key]")
    assert cells.count() == sum(len(v) for v in R.TABLES.values()) * len(s["modes"])
    for i in range(cells.count()):
        c = cells.nth(i)
        key, mode = c.get_attribute("data-key"), c.get_attribute("data-mode")
        assert c.inner_text() == R._fmt(s["modes"][mode]["metrics"][key]["mean"]), (key, mode)
    tasks = page.locator("td[data-task]")  # a repetition's trials summed, per mode (chapter 5's task energy)
    assert tasks.count() == len(R.TASK_ENERGY) * len(s["tasks"]["modes"]) > 0
    for i in range(tasks.count()):
        c = tasks.nth(i)
        key, mode = c.get_attribute("data-task"), c.get_attribute("data-mode")
        m = s["tasks"]["modes"][mode][key]
        want = f"{R._fmt(m['mean'])} ±{R._fmt(m['ci95'])}" if m["n"] > 1 else f"{R._fmt(m['mean'])} -"
        assert c.inner_text() == want, (key, mode)
    page.close()


def test_the_pdf_has_every_page_and_the_csv_the_tables(run, written, tmp_path):
    pdf = written["pdf"]
    r = subprocess.run(["pdftoppm", "-png", "-r", "40", str(pdf), str(tmp_path / "page")], capture_output=True)
    assert r.returncode == 0, r.stderr
    pages = sorted(tmp_path.glob("page-*.png"))
    assert len(pages) == 1 + len(R.TABLES) + 4  # first page, tables, four figures
    from matplotlib.image import imread

    for p in pages:
        img = imread(p)
        assert img.std() > 0.01, f"{p.name} is blank"
    text = subprocess.run(["pdftotext", str(pdf), "-"], capture_output=True, text=True).stdout
    s = run["summary"]
    t = s["modes"]["manual"]["metrics"]["duration_s"]
    assert R._fmt(t["mean"]) in text and "mirror" in text
    # the first page is the HTML page's top, typeset: its title and paragraph, every trial by its time,
    # and no word beyond the page's margins (pdftotext's word boxes, in points)
    first = subprocess.run(["pdftotext", "-f", "1", "-l", "1", "-bbox", str(pdf), "-"], capture_output=True,
                           text=True).stdout
    size = re.search(r'<page width="([\d.]+)" height="([\d.]+)"', first)
    w_pt, h_pt = float(size.group(1)), float(size.group(2))
    boxes = [tuple(float(v) for v in b) + (word,) for *b, word in re.findall(
        r'<word xMin="([\d.]+)" yMin="([\d.]+)" xMax="([\d.]+)" yMax="([\d.]+)">([^<]*)</word>', first)]
    assert boxes and all(18 <= x0 and x1 <= w_pt - 18 and 18 <= y0 and y1 <= h_pt - 18 for x0, y0, x1, y1, _ in boxes)
    words = " ".join(b[4] for b in boxes)
    title, intro = R.heading(s)
    assert " ".join(title.split()) in words and " ".join(intro.split()) in words
    assert sorted(r["at"] for r in s["trial_rows"]) == sorted(b[4] for b in boxes if re.fullmatch(r"\d+:\d\d", b[4]))
    rows = list(csv.DictReader(open(written["csv"])))
    assert len(rows) == sum(len(v) for v in R.TABLES.values()) * len(s["modes"])
    for row in rows:
        want = s["modes"][row["mode"]]["metrics"][row["key"]]["mean"]
        assert (row["mean"] == "" and want is None) or float(row["mean"]) == pytest.approx(want, rel=1e-12)


def test_the_report_is_stored_for_the_patient(run, written):
    from server.storage.store import Store

    st = Store(run["dir"] / "data" / "clinic.db")
    reps = st.reports("MOCK-P01")
    st.close()
    assert any(r["path"] == str(written["html"]) for r in reps)


def test_the_ui_writes_reports_in_a_child_process_the_same_as_the_cli(run, written):
    from controller.errors import ExoError
    from server.app.headless import write_report_in_child

    data = run["dir"] / "data"
    out = run["dir"] / "report-child" / "session.html"
    got = write_report_in_child(data, out, session_id=run["summary"]["run"]["session_id"])
    assert got["html"] == str(out) and out.with_suffix(".pdf").stat().st_size > 10000
    assert out.with_suffix(".csv").read_text() == written["csv"].read_text()
    assert got["summary"]["modes"] == written["cli"]["summary"]["modes"]
    with pytest.raises(ExoError, match=r"session: 9999 is not in the store"):
        write_report_in_child(data, run["dir"] / "nope.html", session_id=9999)


def test_the_comparison_line_counts_the_modes_that_completed_trials():
    """Never "only one mode" for zero (issue 13, item 6)."""
    def summary(**complete):
        return {"comparisons": {}, "modes": {m: {"complete": n, "trials": 2} for m, n in complete.items()}}

    assert R._html_comparisons(summary(manual=0)) == "<p>No mode has completed trials: nothing to compare.</p>"
    assert "Only one mode (manual) has completed trials" in R._html_comparisons(summary(manual=2, hold=0))
    assert "Too few completed trials" in R._html_comparisons(summary(manual=1, hold=1))


def test_the_progress_plot_puts_each_session_at_one_place_whatever_its_modes(tmp_path):
    """Two sessions of two modes each: session 1 at x = 0, session 2 at x = 1 (each row was its
    own x before, so the second session was drawn at 2 and 3)."""
    def summary(sid, means):
        return {"session": {"session_id": sid, "started": f"day {sid}"},
                "modes": {m: {"metrics": {k: {"mean": v, "ci95": 1.0} for k, _ in R.PROGRESS}} for m, v in means.items()}}

    sessions = [summary(4, {"manual": 10.0, "gravity": 8.0}), summary(7, {"manual": 9.0, "gravity": 6.0})]
    out = R.write_progress_report("P", sessions, tmp_path / "p.html")
    pts = R.progress_points(out["rows"], sessions, "duration_s")
    assert pts == {"manual": [(0, 10.0, 1.0), (1, 9.0, 1.0)], "gravity": [(0, 8.0, 1.0), (1, 6.0, 1.0)]}


def test_a_progress_report_without_completed_trials_says_so_and_warns_nothing(tmp_path):
    """`exo-clinic report --patient` for a patient with a session but no trial: no matplotlib
    warning on the console (it printed "No artists with labels found"), the plots say why."""
    import asyncio

    from server.app.clinic import ClinicServer, ServerConfig

    async def session():
        async with ClinicServer(ServerConfig(realtime=False, data_dir=tmp_path, device_options={"patient": None})) as s:
            s.add_patient(patient_id="P-NONE", side="right", height_m=1.7, mass_kg=70, upper_arm_m=0.3,
                          forearm_m=0.27, device_height_m=0.86)
            s.select_patient("P-NONE")
            await s.run_for(0.5)

    import threading

    t = threading.Thread(target=lambda: asyncio.run(session()))  # (the browser tests' loop runs in this thread)
    t.start()
    t.join(timeout=120)
    r = subprocess.run([sys.executable, "-m", "server.app.cli", "--data", str(tmp_path), "report", "--patient",
                        "P-NONE", "--out", str(tmp_path / "progress.html")], capture_output=True, text=True,
                       cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT), timeout=300)
    assert r.returncode == 0, r.stderr
    assert "Warning" not in r.stderr and "warn" not in r.stderr.lower(), r.stderr
    assert "no completed trials" in (tmp_path / "progress.html").read_text()
