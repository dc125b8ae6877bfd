"""Run the CLI in-process as a test would from a shell: the exit code and what it printed."""

from __future__ import annotations

from cellctl.cli import main


def run(capsys, *args: str) -> tuple[int, str, str]:
    """``cellctl ARGS`` through :func:`cellctl.cli.main`: (exit code, stdout, stderr)."""
    try:
        main(list(args))
        code = 0
    except SystemExit as done:
        code = done.code if isinstance(done.code, int) else 1
    out, err = capsys.readouterr()
    return code, out, err
