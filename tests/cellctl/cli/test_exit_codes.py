"""One exit-code table for every command, shown in the README and under every
``--help``; usage errors in one line, bounds in the project's words; the
``--socket`` help whole (rich markup would eat its bracketed text)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from cellctl.cli import command
from cellctl.cli.common import EXIT_CODES
from tests.cellctl.cli_run import run

REPO = Path(__file__).resolve().parents[3]


def _paths(cmd, prefix=()):
    subs = getattr(cmd, "commands", {})
    if not subs:
        yield prefix
    for name, sub in subs.items():
        yield from _paths(sub, (*prefix, name))


COMMANDS = sorted(p for p in _paths(command()) if p)


def test_the_readme_shows_the_table():
    readme = (REPO / "README.md").read_text()
    for code, text in EXIT_CODES.items():
        assert re.search(rf"^\| {code} \| {re.escape(text.split(' (')[0])}", readme, re.M), (code, text)


@pytest.mark.parametrize("path", COMMANDS, ids=" ".join)
def test_every_help_ends_with_the_exit_codes_and_keeps_the_socket_text(path, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "250")
    code, out, _ = run(capsys, *path, "--help")
    assert code == 0
    flat = " ".join(out.split())
    assert "Exit codes: 0 done · 1 refused or failed · 2 bad input · 3 no daemon · 4 permission denied." in flat
    if re.search(r"│ --socket ", flat):  # the option's row
        assert "Control socket [env CELLCTL_SOCKET;" in flat, flat


def test_a_missing_argument_is_one_line_with_code_2(capsys):
    code, out, err = run(capsys, "jog", "joint")
    assert code == 2 and out == ""
    assert err.splitlines() == ["cellctl jog joint: error: Missing argument 'name'. (`cellctl jog joint --help`)"]


@pytest.mark.parametrize("args, message", [
    (("status", "--interval", "100"), "cellctl status: error: '--interval' must be at most 60, got 100"),
    (("jog", "joint", "S1", "45"), "cellctl: error: jog joint: STEP_DEG must be within ±30 deg, got 45"),
    (("jog", "joint", "S1", "--continuous", "-31"),
     "cellctl: error: jog joint: --continuous must be within ±30 deg/s, got -31"),
    (("jog", "cart", "z", "150"), "cellctl: error: jog cart: STEP must be within ±100 mm, got 150"),
    (("logs", "-n", "0"), "cellctl logs: error: '-n' / '--lines' must be at least 1, got 0"),
])
def test_range_errors_are_in_the_projects_words_with_code_2(args, message, capsys):
    code, _, err = run(capsys, *args, "--socket", "/nonexistent/control.sock")
    assert code == 2
    assert err.splitlines()[0].startswith(message), err
    assert "Input should be" not in err and len(err.splitlines()) == 1


def test_no_daemon_is_code_3_in_a_real_process():
    result = subprocess.run([sys.executable, "-m", "cellctl", "status", "--socket", "/nonexistent/control.sock"],
                            capture_output=True, text=True, timeout=60, cwd=REPO)
    assert result.returncode == 3
    assert result.stderr.splitlines() == [
        "cellctl: error: no daemon at /nonexistent/control.sock (is cellctl.service running? --socket or "
        "CELLCTL_SOCKET pick another socket)"]
