"""The session report as a PDF: a first page typeset like the HTML page's top (title, the same
paragraph, data quality, the trials by session time, insertions, comparisons), the tables, then
the figures. Text is wrapped by measuring it with the renderer, so no line runs off the page."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
from matplotlib.backends.backend_pdf import PdfPages

from protocols import report as R

A4_IN = (8.27, 11.69)
MARGIN_IN = 0.6
PT_IN = 1 / 72


class Flow:
    """Text set top to bottom on A4 pages, wrapped to the margins; a new page when one is full."""

    def __init__(self, pdf: PdfPages):
        self.pdf, self.fig, self.y_in = pdf, None, 0.0

    def _page(self) -> None:
        self.close()
        self.fig = plt.figure(figsize=A4_IN)
        self.renderer = self.fig.canvas.get_renderer()
        self.y_in = A4_IN[1] - MARGIN_IN

    def close(self) -> None:
        if self.fig is not None:
            self.pdf.savefig(self.fig)
            plt.close(self.fig)
            self.fig = None

    def _width_in(self, text: str, size: float, weight: str) -> float:
        t = self.fig.text(0, 0, text, fontsize=size, weight=weight)
        w = t.get_window_extent(self.renderer).width / self.fig.dpi
        t.remove()
        return w

    def _lines(self, text: str, size: float, weight: str, width_in: float) -> list[str]:
        lines, line = [], ""
        for word in text.split():
            trial = f"{line} {word}".strip()
            if line and self._width_in(trial, size, weight) > width_in:
                lines.append(line)
                line = word
            else:
                line = trial
        return lines + [line] if line else lines

    def _need(self, height_in: float) -> None:
        if self.fig is None or self.y_in - height_in < MARGIN_IN:
            self._page()

    def text(self, text: str, size: float = 9.5, weight: str = "normal", indent_in: float = 0.0,
             before_pt: float = 0.0, bullet: bool = False) -> None:
        """A paragraph (or a bullet item), wrapped to the page's width."""
        left = MARGIN_IN + indent_in + (0.18 if bullet else 0.0)
        self._need(1.0 * size * PT_IN)  # a page exists to measure on
        lines = self._lines(text, size, weight, A4_IN[0] - MARGIN_IN - left)
        step = 1.35 * size * PT_IN
        self._need(before_pt * PT_IN + step * len(lines))
        self.y_in -= before_pt * PT_IN
        for i, line in enumerate(lines):
            self.y_in -= step
            if bullet and i == 0:
                self.fig.text((left - 0.14) / A4_IN[0], self.y_in / A4_IN[1], "\u2022", fontsize=size)
            self.fig.text(left / A4_IN[0], self.y_in / A4_IN[1], line, fontsize=size, weight=weight)

    def table(self, header: list[str], rows: list[list[str]], size: float = 7.5) -> None:
        """Columns as wide as their widest cell (measured), the type made smaller until they fit the page."""
        self._need(1.0)
        usable = A4_IN[0] - 2 * MARGIN_IN
        while True:
            widths = [max(self._width_in(c, size, "bold" if i == 0 else "normal")
                          for i, c in enumerate([h] + [r[j] for r in rows])) for j, h in enumerate(header)]
            if sum(widths) + 0.12 * (len(widths) - 1) <= usable or size <= 5:
                break
            size -= 0.5
        x_in = [sum(widths[:j]) + 0.12 * j for j in range(len(widths))]
        for cells, weight in [(header, "bold")] + [(r, "normal") for r in rows]:
            step = 1.4 * size * PT_IN
            self._need(step)
            self.y_in -= step
            for cell, x in zip(cells, x_in):
                self.fig.text((MARGIN_IN + x) / A4_IN[0], self.y_in / A4_IN[1], cell, fontsize=size, weight=weight)


def _first_pages(pdf: PdfPages, summary: dict) -> None:
    title, intro = R.heading(summary)
    f = Flow(pdf)
    f.text(title, size=16, weight="bold")
    f.text(intro, before_pt=6)
    f.text("Data quality", size=11, weight="bold", before_pt=12)
    for issue in summary["issues"] or ["none"]:
        f.text(issue, bullet=True)
    f.text("Trials, by session time", size=11, weight="bold", before_pt=12)
    f.table([label for _, label in R.TRIAL_COLUMNS],
            [[R.trial_cell(r, k) for k, _ in R.TRIAL_COLUMNS] for r in summary["trial_rows"]])
    if not summary["trial_rows"]:
        f.text("No trials.")
    f.text("Insertions (section 4.2)", size=11, weight="bold", before_pt=12)
    for item in summary.get("insertions") or ["no peg trials"]:
        f.text(item, bullet=True)
    f.text("Comparisons between modes", size=11, weight="bold", before_pt=12)
    if not summary["comparisons"]:
        f.text(R.comparison_absent(summary))
    for key, c in summary["comparisons"].items():
        a = c["anova"].get("mode", {})
        f.text(f"{R.LABELS.get(key, key)}: ANOVA F = {R._fmt(a.get('F'))}, p = {R._fmt(a.get('p'))}; "
               f"modes (marginal means, Tukey-Kramer) {R.comparison_pairs(c)}",
               bullet=True)
    f.close()


def write(figs: list, summary: dict, path: Path) -> None:
    """The whole PDF: first pages, one page per table, then the figures (drawn once, shared with the HTML)."""
    with PdfPages(path) as pdf:
        _first_pages(pdf, summary)
        modes = list(summary["modes"])
        for table, measures in R.TABLES.items():
            fig, ax = plt.subplots(figsize=(11.69, 0.5 + 0.32 * (len(measures) + 2)))
            ax.axis("off")
            cells = []
            for k, label in measures:
                row = [label]
                for m in modes:
                    s = summary["modes"][m]["metrics"].get(k, {})
                    ci = R._fmt(s.get("ci95"))
                    row.append(f"{R._fmt(s.get('mean'))}" + ("" if ci == "-" else f" \u00b1 {ci}")
                               + f" (max {R._fmt(s.get('max'))})")
                cells.append(row)
            tbl = ax.table(cellText=cells, colLabels=["measure"] + modes, loc="center")
            tbl.auto_set_font_size(False)
            tbl.set_fontsize(7)
            ax.set_title(table, fontsize=10)
            pdf.savefig(fig)
            plt.close(fig)
        for _, fig in figs:
            pdf.savefig(fig)
