"""``cellctl streamer --config FILE``: the servo streamer process (systemd/cellctl-streamer.service).

The process that owns the servo bus (:mod:`drivers.servo.streamer`), started
from the cell's file so that it and the daemon read one servo section: the
daemon reaches it with ``servo.backend: streamer`` at ``servo.streamer.socket``.
"""

from __future__ import annotations

from pathlib import Path

import typer


def streamer(
    config: Path = typer.Option(..., "--config", help="Cell configuration: its servo section (and arm file)."),
) -> None:
    """Own the servo bus until SIGTERM: SYNC, set-points and feedback, for the daemon."""
    from cellctl.config.cell import load_cell_config
    from drivers.servo.streamer.__main__ import run

    cell = load_cell_config(config, check_files=False)
    servo = cell.servo.model_copy(update={"backend": cell.servo.streamer.bus_backend})
    raise typer.Exit(run(servo))


def register(app: typer.Typer) -> None:
    app.command("streamer")(streamer)
