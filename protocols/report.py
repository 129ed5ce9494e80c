"""Reports a therapist reads at a glance: per session and per patient over time.

``summarise`` turns a ``SessionAnalysis`` into numbers (per mode mean, 95 % CI and max of every
measure, the main-effects ANOVA and the multiple comparison of the modes on the model's marginal
means, data-quality issues): the CLI prints exactly
this as JSON and the report shows exactly this. ``write_session_report`` writes a self-contained
HTML file (plots as inline SVG), a PDF (same plots and tables, matplotlib) and the tables as CSV.
``write_progress_report`` does the same across a patient's sessions.
"""

from __future__ import annotations

import csv
import html
import io
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import numpy as np  # noqa: E402

from protocols import stats  # noqa: E402
from protocols.metrics import PROFILE_POINTS, SENSOR_LABELS, SessionAnalysis, session_clock  # noqa: E402

COLORS = ["#222222", "#c0392b", "#27ae60", "#2471a3", "#8e44ad", "#d68910"]
TABLES = {
    "Force and torque (table 4.2)": [(f"force_mean_n.{k}", f"{v} force (N)") for k, v in
                                     list(SENSOR_LABELS.items()) + [("all", "All")]] +
                                    [(f"torque_mean_nm.{k}", f"{v} torque (N m)") for k, v in
                                     list(SENSOR_LABELS.items()) + [("all", "All")]],
    "Path length (table 4.3)": [("path_tip_m", "Tip (m)"), ("path_elbow_m", "Elbow (m)")],
    "Completion time (table 4.4)": [("duration_s", "Completion time (s)")],
    "Interaction energy (table 4.5)": [("energy_total_j", "Overall (J)"), ("energy_neg_j", "Negative (J)"),
                                       ("energy_pos_j", "Positive (J)")],
    "Insertion (section 4.2)": [("inserted", "Peg inserted (% of trials)"),
                                ("t_insert_s", "Time to insertion (s)"),
                                ("tip_force_insert_n", "Tip force at insertion (N)")],
    "Mirror therapy (both arms)": [("mirror_error_p95_cm", "Affected hand off the mirrored path, p95 (cm)"),
                                   ("mirror_error_max_cm", "... at most (cm)"),
                                   ("mirror_swivel_max_deg", "Elbow swivel off the mirrored one, at most (deg)"),
                                   ("energy_pos_j", "Affected arm: the patient's work on the device (J)"),
                                   ("energy_neg_j", "Affected arm: the device's work on the patient (J, negative)"),
                                   ("other_energy_pos_j", "Unaffected arm: the patient's work (J)"),
                                   ("other_energy_neg_j", "Unaffected arm: the device's work (J, negative)")],
    "Movement quality": [("sparc", "SPARC (tip speed)"), ("peak_speed_mps", "Peak tip speed (m/s)"),
                         ("speed_peaks", "Speed peaks"), ("path_ratio", "Path-length ratio")],
}
LABELS = {key: label for measures in TABLES.values() for key, label in measures} | {
    "energy_total_j": "Overall energy (J)", "energy_neg_j": "Negative energy (J)", "energy_pos_j": "Positive energy (J)",
    "path_tip_m": "Tip path (m)", "path_elbow_m": "Elbow path (m)"}  # the names the comparisons print
COMPARED = ["duration_s", "force_mean_n.all", "energy_pos_j", "energy_neg_j", "path_tip_m", "path_elbow_m", "sparc"]
TASK_ENERGY = (("energy_pos_j", "positive"), ("energy_neg_j", "negative"), ("energy_total_j", "overall"))
# the dissertation's task interaction energy (J) per mode, where it reports one (section 5.5, table 5.2)
TASK_REFERENCE = {"swivel-reach": {"task-admittance": 46.79, "swivel-admittance": 42.07}}


def task_energy(trials) -> dict:
    """A task is one repetition through every target of the protocol in one mode (chapter 5's RP ->
    T1 -> RP -> T2 -> RP -> T3 -> RP): per mode, each measure of ``TASK_ENERGY`` summed over a
    repetition's trials where all of them completed (mean, 95 % CI, n), and the modes compared on
    the task sums (one-way ANOVA and the comparison of its means)."""
    targets = {t.target for t in trials}
    by = {}
    for t in trials:
        if t.status == "complete":
            by.setdefault((t.mode, t.repetition), {})[t.target] = t.scalars()
    sums = {}
    for (mode, _), done in by.items():  # (in the order the trials ran)
        if len(targets) > 1 and set(done) == targets:
            for key, _ in TASK_ENERGY:
                sums.setdefault(mode, {}).setdefault(key, []).append(sum(v[key] for v in done.values()))
    out = {"modes": {m: {k: stats.mean_ci(v) for k, v in d.items()} for m, d in sums.items()}}
    if len(sums) >= 2:
        vals = [x for d in sums.values() for x in d["energy_pos_j"]]
        labels = [m for m, d in sums.items() for _ in d["energy_pos_j"]]
        out["energy_pos_j"] = {"anova": stats.anova(vals, {"mode": labels}),
                               "multiple": stats.marginal_comparison(vals, {"mode": labels}, "mode")}
    return out


def summarise(a: SessionAnalysis) -> dict:
    modes = a.modes()
    per_mode = {}
    for mode in modes:
        trials = [t for t in a.trials if t.mode == mode]
        complete = [t for t in trials if t.status == "complete"]
        rows = [t.scalars() for t in complete]
        keys = rows[0].keys() if rows else []
        per_mode[mode] = {"trials": len(trials), "complete": len(complete),
                          "metrics": {k: stats.mean_ci([r[k] for r in rows]) for k in keys}}
    comparisons = {}
    complete = [t for t in a.trials if t.status == "complete"]
    if len({t.mode for t in complete}) >= 2:
        for key in COMPARED:
            vals = [t.scalars()[key] for t in complete]
            factors = {"mode": [t.mode for t in complete]}
            if len({t.target for t in complete}) > 1:
                factors["target"] = [t.target for t in complete]
            comparisons[key] = {"anova": stats.anova(vals, factors),
                                "multiple": stats.marginal_comparison(vals, factors, "mode")}
    rows = trial_rows(a)
    return {"session": a.session, "protocol": (a.protocol or {}).get("protocol"),
            "seed": (a.protocol or {}).get("seed"), "modes": per_mode, "unavailable_modes": a.unavailable_modes,
            "comparisons": comparisons, "tasks": task_energy(a.trials), "issues": a.issues, "trials": len(a.trials),
            "trial_rows": rows,
            "insertions": [f"at {r['at']}, {r['mode']}, target {r['target']}, repetition {r['repetition']}: "
                           f"{t.insertion['note']}" for r, t in zip(rows, a.trials) if t.insertion is not None]}


def trial_rows(a: SessionAnalysis) -> list[dict]:
    """One row per trial, labelled by its time in the session (``m:ss`` from the recording's start)."""
    t0 = float(a.session.get("t0_s", 0.0))  # (set by ``metrics.analyse``)
    rows = []
    for t in a.trials:
        v = t.scalars()
        rows.append({"at": session_clock(t.t_press_s - t0), "t_session_s": t.t_press_s - t0, "mode": t.mode,
                     "target": t.target, "repetition": t.repetition + 1, "status": t.status,
                     "duration_s": v["duration_s"], "force_mean_n.all": v["force_mean_n.all"],
                     "energy_pos_j": v["energy_pos_j"],
                     "inserted": None if t.insertion is None else bool(t.insertion["inserted"])})
    return rows


# ---------------------------------------------------------------- figures
def _profiles_figure(a: SessionAnalysis, kind: str, title: str, unit: str):
    names = [f"{kind}.{k}" for k in SENSOR_LABELS] + ([f"{kind}.all"] if kind != "power" else [f"{kind}.total"])
    fig, axes = plt.subplots(1, len(names), figsize=(3.0 * len(names), 2.6), sharex=True)
    x = np.linspace(0, 100, PROFILE_POINTS)
    for ax, name in zip(axes, names):
        drawn = False
        for c, mode in enumerate(a.modes()):
            curves = [t.profiles[name] for t in a.trials if t.mode == mode and t.status == "complete" and name in t.profiles]
            if curves:
                ax.plot(x, np.mean(curves, axis=0), color=COLORS[c % len(COLORS)], label=mode, lw=1.4)
                drawn = True
        if not drawn:  # an empty plot says so, rather than showing bare axes
            ax.text(0.5, 0.5, "no completed trials", ha="center", va="center", transform=ax.transAxes, fontsize=8,
                    color="#777")
        label = name.split(".", 1)[1]
        ax.set_title(SENSOR_LABELS.get(label, label.capitalize()), fontsize=9)
        ax.set_xlabel("task completion (%)", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0].set_ylabel(unit, fontsize=8)
    if axes[-1].get_legend_handles_labels()[0]:
        axes[-1].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def _distributions_figure(a: SessionAnalysis):
    keys = [("energy_total_j", "Total energy (J)"), ("energy_neg_j", "Negative energy (J)"),
            ("energy_pos_j", "Positive energy (J)"), ("duration_s", "Completion time (s)")]
    fig, axes = plt.subplots(1, 4, figsize=(12, 2.6))
    for ax, (key, label) in zip(axes, keys):
        data, names = [], []
        for mode in a.modes():
            vals = [t.scalars()[key] for t in a.trials if t.mode == mode and t.status == "complete"]
            vals = [v for v in vals if v is not None and math.isfinite(v)]
            if vals:
                data.append(vals)
                names.append(mode)
        if data:
            ax.boxplot(data, tick_labels=names)
        ax.set_title(label, fontsize=9)
        ax.tick_params(labelsize=7)
    fig.suptitle("Distribution of interaction energy and completion time (figure 4.5)", fontsize=10)
    fig.tight_layout()
    return fig


def figures(a: SessionAnalysis) -> list:
    return [("force", _profiles_figure(a, "force", "Average interaction force (figure 4.3)", "N")),
            ("torque", _profiles_figure(a, "torque", "Average interaction torque (figure 4.4)", "N m")),
            ("power", _profiles_figure(a, "power", "Average interaction power (figure 4.6)", "W")),
            ("distributions", _distributions_figure(a))]


def _svg(fig) -> str:
    buf = io.StringIO()
    fig.savefig(buf, format="svg")
    text = buf.getvalue()
    return text[text.index("<svg"):]


# ---------------------------------------------------------------- tables
def table_rows(summary: dict) -> list[dict]:
    """Every table cell as a row: table, measure, mode, n, mean, ci95, max."""
    rows = []
    for table, measures in TABLES.items():
        for key, label in measures:
            for mode, m in summary["modes"].items():
                s = m["metrics"].get(key, {"n": 0, "mean": None, "ci95": None, "max": None})
                rows.append({"table": table, "measure": label, "key": key, "mode": mode, "n": s["n"],
                             "mean": s["mean"], "ci95": s["ci95"], "max": s["max"]})
    return rows


def _fmt(x, digits=3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}" if abs(x) < 1000 else f"{x:.0f}"


def _pm(ci) -> str:
    """A confidence half-width, or a bare dash where there is none (never "±-")."""
    text = _fmt(ci)
    return text if text == "-" else f"&plusmn;{text}"


TRIAL_COLUMNS = [("at", "session time"), ("mode", "mode"), ("target", "target"), ("repetition", "repetition"),
                 ("status", "status"), ("duration_s", "completion time (s)"), ("force_mean_n.all", "mean force (N)"),
                 ("energy_pos_j", "positive energy (J)"), ("inserted", "peg in")]


def trial_cell(row: dict, key: str) -> str:
    v = row[key]
    if key == "inserted":
        return "-" if v is None else ("yes" if v else "no")
    return _fmt(v) if isinstance(v, float) or v is None else str(v)


def _html_trials(summary: dict) -> str:
    head = "".join(f"<th>{html.escape(label)}</th>" for _, label in TRIAL_COLUMNS)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(trial_cell(r, k))}</td>" for k, _ in TRIAL_COLUMNS) + "</tr>"
                   for r in summary["trial_rows"])
    return f"<table class='metrics' id='trials'><tr>{head}</tr>{body}</table>" if body else "<p>No trials.</p>"


def _html_tables(summary: dict) -> str:
    modes = list(summary["modes"])
    parts = []
    for table, measures in TABLES.items():
        head = "".join(f"<th colspan=3>{html.escape(m)}</th>" for m in modes)
        sub = "".join("<th>mean</th><th>95% CI</th><th>max</th>" for _ in modes)
        body = []
        for key, label in measures:
            cells = []
            for mode in modes:
                s = summary["modes"][mode]["metrics"].get(key, {})
                cells.append(f"<td data-key='{key}' data-mode='{html.escape(mode)}'>{_fmt(s.get('mean'))}</td>"
                             f"<td>{_pm(s.get('ci95'))}</td><td>{_fmt(s.get('max'))}</td>")
            body.append(f"<tr><th>{html.escape(label)}</th>{''.join(cells)}</tr>")
        parts.append(f"<h3>{html.escape(table)}</h3><table class='metrics'><tr><th></th>{head}</tr>"
                     f"<tr><th></th>{sub}</tr>{''.join(body)}</table>")
    return "\n".join(parts)


def _html_tasks(summary: dict) -> str:
    tasks = summary.get("tasks", {}).get("modes", {})
    if not tasks:
        return "<p id='tasks'>No repetition went through every target in one mode.</p>"
    ref = TASK_REFERENCE.get(summary.get("protocol") or "", {})
    head = "".join(f"<th>{label} (J)</th>" for _, label in TASK_ENERGY)
    body = "".join(
        f"<tr><th>{html.escape(m)}</th>"
        + "".join(f"<td data-task='{k}' data-mode='{html.escape(m)}'>{_fmt(d[k]['mean'])} {_pm(d[k]['ci95'])}</td>"
                  for k, _ in TASK_ENERGY)
        + f"<td>{d['energy_pos_j']['n']}</td><td>{_fmt(ref.get(m)) if m in ref else ''}</td></tr>"
        for m, d in tasks.items())
    pairs = summary["tasks"].get("energy_pos_j", {}).get("multiple", {}).get("pairs", {})
    test = "".join(f"<li>positive energy, {html.escape(k)}: {_fmt(v['difference'])} J "
                   f"({_fmt(v['ci95'][0])} .. {_fmt(v['ci95'][1])}), p {_fmt(v['p'])}</li>" for k, v in pairs.items())
    return (f"<table class='metrics' id='tasks'><tr><th></th>{head}<th>tasks</th><th>dissertation (J)</th></tr>{body}"
            f"</table><ul>{test}</ul>")


def comparison_absent(summary: dict) -> str:
    """Why there is no comparison between modes (never "only one mode" for zero)."""
    done = [m for m, v in summary["modes"].items() if v.get("complete", 0) > 0]
    if not done:
        return "No mode has completed trials: nothing to compare."
    if len(done) == 1:
        return f"Only one mode ({done[0]}) has completed trials: no comparison between modes."
    return "Too few completed trials per mode for a comparison between modes."


def comparison_pairs(c: dict) -> str:
    """A comparison's pairs of modes (Tukey-Kramer on the ANOVA model's marginal means) in one
    line: "manual vs gravity: p = 0.03 *" (* p < 0.05)."""
    return "; ".join(f"{k}: p = {_fmt(v['p'])}{' *' if v['significant'] else ''}" for k, v in c["multiple"]["pairs"].items())


def _html_comparisons(summary: dict) -> str:
    if not summary["comparisons"]:
        return f"<p>{html.escape(comparison_absent(summary))}</p>"
    rows = []
    for key, c in summary["comparisons"].items():
        a = c["anova"].get("mode", {})
        pairs = comparison_pairs(c)
        rows.append(f"<tr><th>{html.escape(LABELS.get(key, key))}</th><td>F = {_fmt(a.get('F'))}, p = {_fmt(a.get('p'))}</td>"
                    f"<td>{html.escape(pairs)}</td></tr>")
    return ("<table class='metrics'><tr><th>measure</th><th>ANOVA, mode</th><th>modes compared on the model's marginal means (Tukey-Kramer, * p &lt; 0.05)</th></tr>"
            + "".join(rows) + "</table>")


CSS = """body{font-family:system-ui,sans-serif;margin:24px;color:#222}table.metrics{border-collapse:collapse;
margin:6px 0 18px}table.metrics td,table.metrics th{border:1px solid #ccc;padding:3px 7px;font-size:13px;
text-align:right}.issues{background:#fff4e5;border:1px solid #e0a040;padding:8px 14px}.figure svg{max-width:100%;
height:auto}h1{font-size:22px}"""


def heading(summary: dict) -> tuple[str, str]:
    """The report's title and first paragraph, the same words in the HTML page and the PDF."""
    s = summary["session"]
    counts = ", ".join(f"{m}: {v['complete']} of {v['trials']} complete" for m, v in summary["modes"].items())
    unavailable = ", ".join(summary["unavailable_modes"]) or "none"
    return (f"Session {s.get('session_id')}: patient {s.get('patient_id')} ({s.get('side')} arm)",
            (f"Protocol {summary['protocol']}, seed {summary['seed']}, started {s.get('started')} on the "
             f"{s.get('device')} device. Trials: {counts or 'none'}. Modes not available: {unavailable}."))


def session_html(a: SessionAnalysis, summary: dict, figs: list | None = None) -> str:
    """The report page; ``figs`` (from ``figures(a)``) are drawn into it as inline SVG."""
    s = summary["session"]
    own = figs is None
    figs = figures(a) if own else figs
    figs = "".join(f"<div class='figure' id='fig-{name}'>{_svg(fig)}</div>" for name, fig in figs)
    if own:
        plt.close("all")
    issues = "".join(f"<li>{html.escape(i)}</li>" for i in summary["issues"]) or "<li>none</li>"
    insertions = "".join(f"<li>{html.escape(i)}</li>" for i in summary.get("insertions", [])) or \
        "<li>no peg trials</li>"
    title, intro = heading(summary)
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>Session {html.escape(str(s.get('session_id')))}
report</title><style>{CSS}</style></head><body>
<h1>{html.escape(title)}</h1>
<p id="intro">{html.escape(intro)}</p>
<div class="issues"><b>Data quality</b><ul id="issues">{issues}</ul></div>
<h2>Trials, by session time</h2>{_html_trials(summary)}
<h2>Tables</h2>{_html_tables(summary)}
<h2>Task energy (a repetition through every target)</h2>{_html_tasks(summary)}
<h2>Insertions (section 4.2)</h2><ul id="insertions">{insertions}</ul>
<h2>Comparisons between modes</h2>{_html_comparisons(summary)}
<h2>Profiles and distributions</h2>{figs}
</body></html>"""


def write_session_report(a: SessionAnalysis, out: str | Path) -> dict:
    """Write ``out`` (.html), the PDF and the CSV tables beside it; returns the summary and paths."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    summary = summarise(a)
    figs = figures(a)  # drawn once, saved as SVG into the page and into the PDF (half the time of drawing twice)
    try:
        out.write_text(session_html(a, summary, figs), encoding="utf-8")
        pdf_path, csv_path = out.with_suffix(".pdf"), out.with_suffix(".csv")
        from protocols import report_pdf  # (it draws with this module's tables and words)

        report_pdf.write(figs, summary, pdf_path)
    finally:
        for _, fig in figs:
            plt.close(fig)
    with open(csv_path, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=["table", "measure", "key", "mode", "n", "mean", "ci95", "max"])
        w.writeheader()
        w.writerows(table_rows(summary))
    return {"summary": summary, "html": str(out), "pdf": str(pdf_path), "csv": str(csv_path)}


# ---------------------------------------------------------------- progress over sessions
PROGRESS = [("duration_s", "Completion time (s)"), ("force_mean_n.all", "Mean force, all (N)"),
            ("energy_pos_j", "Positive energy (J)"), ("path_tip_m", "Tip path (m)"), ("sparc", "SPARC")]


def progress_points(rows: list[dict], sessions: list[dict], key: str) -> dict:
    """Per mode, (x, mean, ci95) of one measure: x is the session's place, oldest first, so that two
    modes of one session share an x and each session has one."""
    order = {s["session"].get("session_id"): i for i, s in enumerate(sessions)}
    out: dict = {}
    for r in rows:
        if r[key] is not None:
            out.setdefault(r["mode"], []).append((order[r["session_id"]], r[key], r[key + ".ci95"]))
    return out


def write_progress_report(patient_id: str, sessions: list[dict], out: str | Path) -> dict:
    """Per-patient progress: ``sessions`` is a list of ``summarise`` outputs, oldest first."""
    out = Path(out)
    rows = []
    for s in sessions:
        for mode, m in s["modes"].items():
            row = {"session_id": s["session"].get("session_id"), "started": s["session"].get("started"), "mode": mode}
            for key, _ in PROGRESS:
                v = m["metrics"].get(key, {})
                row[key], row[key + ".ci95"] = v.get("mean"), v.get("ci95")
            rows.append(row)
    fig, axes = plt.subplots(1, len(PROGRESS), figsize=(3.2 * len(PROGRESS), 2.6))
    modes = sorted({r["mode"] for r in rows})
    for ax, (key, label) in zip(axes, PROGRESS):
        drawn = False
        for c, mode in enumerate(modes):
            pts = progress_points(rows, sessions, key).get(mode, [])
            if pts:
                ax.errorbar([p[0] for p in pts], [p[1] for p in pts], yerr=[p[2] or 0 for p in pts], marker="o",
                            color=COLORS[c % len(COLORS)], label=mode, capsize=3)
                drawn = True
        if not drawn:  # an empty plot says so (and no empty legend: matplotlib warned on the console)
            ax.text(0.5, 0.5, "no completed trials", ha="center", va="center", transform=ax.transAxes, fontsize=8,
                    color="#777")
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("session", fontsize=8)
        ax.set_xticks(range(len(sessions)), [str(s["session"].get("session_id")) for s in sessions], fontsize=7)
    if axes[-1].get_legend_handles_labels()[0]:
        axes[-1].legend(fontsize=7)
    fig.tight_layout()
    svg = _svg(fig)
    pdf_path, csv_path = out.with_suffix(".pdf"), out.with_suffix(".csv")
    fig.savefig(pdf_path)
    plt.close(fig)
    head = "".join(f"<th>{html.escape(label)}</th>" for _, label in PROGRESS)
    body = "".join("<tr>" + f"<td>{r['session_id']}</td><td>{html.escape(str(r['started']))}</td>"
                   f"<td>{html.escape(r['mode'])}</td>" +
                   "".join(f"<td>{_fmt(r[k])} &plusmn; {_fmt(r[k + '.ci95'])}</td>" for k, _ in PROGRESS) + "</tr>"
                   for r in rows)
    out.write_text(f"""<!doctype html><html><head><meta charset="utf-8"><title>Progress of {html.escape(patient_id)}
</title><style>{CSS}</style></head><body><h1>Progress of patient {html.escape(patient_id)}</h1>
<p>{len(sessions)} sessions.</p><table class="metrics"><tr><th>session</th><th>started</th><th>mode</th>{head}</tr>
{body}</table><div class="figure">{svg}</div></body></html>""", encoding="utf-8")
    with open(csv_path, "w", newline="", encoding="utf-8") as f:
        if rows:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    return {"html": str(out), "pdf": str(pdf_path), "csv": str(csv_path), "rows": rows}
