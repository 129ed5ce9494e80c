"""The README's demo as a new user runs it, timed: `exo-clinic serve --mock` (its own choice of
loop), a headless Chromium on the therapist's page and another on the patient's screen; sign
in, add a patient, start a session, run peg-in-hole protocols back to back for the given
minutes, end the session and open its report.

    python bench/demo.py [--minutes 10] [--protocol peg-in-hole] --json

Prints one JSON object: the loop the demo chose, the protocols and trials run and how each
trial ended, the faults latched during the session (from its recording), how far the arm moved,
which of the report's tables are filled, and the wall time. Target (issue 13): 0 faults, every
trial complete, the arm moving, every table filled.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from browser_clinic import chromium, click, open_session, running_clinic, sign_in  # noqa: E402

PASSWORD = "demo-password-12"


def recording_facts(path: str) -> dict:
    """Faults and trial ends from the session's recording, and how far the hand moved."""
    import numpy as np

    from server.storage import reading

    rec = reading.read(path)
    faults = [e for e in rec.events if e.get("kind") == "fault"]
    ends = [e.get("status") for e in rec.events if e.get("kind") == "trial_end"]
    q = rec.column("q_rad")
    span = float(np.degrees(np.max(np.ptp(q, axis=0)))) if len(q) else 0.0
    return {"faults": [f.get("code") for f in faults], "trial_ends": {s: ends.count(s) for s in set(ends)},
            "joint_range_deg_max": round(span, 1), "ticks": int(len(rec.ticks))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--protocol", default="peg-in-hole")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    exe = chromium()
    out: dict = {"minutes": args.minutes, "protocol": args.protocol}
    with running_clinic("exo-bench-demo-", "demo", PASSWORD) as clinic:
        out["start_s"], out["loop"] = clinic["start_s"], clinic["loop"]
        patient_url = re.search(r"the patient's screen \(read-only, for a display facing the patient\): (\S+)",
                                clinic["log"]).group(1)
        t0, data, port = clinic["t0"], clinic["data"], clinic["port"]
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=exe, headless=True, args=["--no-sandbox"])
            screen = b.new_page(viewport={"width": 1280, "height": 800})
            screen.goto(patient_url)
            page = b.new_page(viewport={"width": 1280, "height": 900})
            page.set_default_timeout(120000)
            page.goto(f"http://127.0.0.1:{port}")
            sign_in(page, "demo", PASSWORD)
            open_session(page, "DEMO-1", args.protocol)
            runs, end_at = 0, time.monotonic() + 60 * args.minutes
            while time.monotonic() < end_at:
                page.wait_for_timeout(300)
                click(page, "Start protocol")
                done = re.compile(rf"{re.escape(args.protocol)} \(session \d+, patient DEMO-1\): (done|aborted)")
                page.get_by_text(done).wait_for(timeout=int(60 * 60 * 1000))
                runs += 1
            out["protocol_runs"] = runs
            page.get_by_role("tab", name="Reports").click()
            click(page, "End the session and write its report")
            click(page, "Yes, end the session and write its report")
            report = page.locator(".exo-report")
            report.locator("svg").first.wait_for(timeout=300000)
            heads = report.locator("h3").all_inner_texts()
            tables = report.locator("table")
            out["report"] = {"sections": heads, "tables": tables.count(),
                             "empty_tables": sum(1 for i in range(tables.count()) if tables.nth(i).locator("td").count() == 0),
                             "figures": report.locator("div.figure svg").count()}
            b.close()
        rec = sorted((os.path.join(r, f) for r, _, fs in os.walk(os.path.join(data, "recordings")) for f in fs
                      if f.endswith(".mcap")), key=os.path.getmtime)[-1]
        out.update(recording_facts(rec))
        out["wall_s"] = round(time.monotonic() - t0, 1)
        print(json.dumps(out) if args.json else json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
