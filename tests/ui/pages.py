"""Page helpers for driving the clinic UI in a real browser (Playwright), shared by the browser
tests and the browser benchmarks (bench/browser_clinic.py, bench/estop.py, bench/ui_session.py)."""

from __future__ import annotations

import socket


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def field(page, label):
    """A viser text or number input by its label."""
    return page.locator(f'xpath=//label[normalize-space()="{label}"]/../../..//input').first


def area(page, label):
    return page.locator(f'xpath=//label[normalize-space()="{label}"]/../../..//textarea').first


def click(page, name):
    page.get_by_role("button", name=name, exact=True).click()


def choose(page, label, option):
    field(page, label).click()
    page.get_by_role("option", name=option, exact=True).click()
