"""``cellctl daemon --config FILE``: the long-running service (systemd Type=notify)."""

from __future__ import annotations

import os
from pathlib import Path

import typer


def daemon(
    config: Path = typer.Option(None, "--config", help="Cell configuration (e.g. config/cell.sim.yaml)."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Run the PackML machine without any device."),
    socket_path: str = typer.Option(None, "--socket", help="Control socket \\[env CELLCTL_SOCKET; /run/cellctl/control.sock]."),
    audit: Path = typer.Option(Path("/var/log/cellctl/audit.jsonl"), "--audit", help="Audit log (JSON lines)."),
    ledger: Path = typer.Option(None, "--ledger",
                                help="Item ledger (SQLite) [cycle.ledger of --config; /var/lib/cellctl/ledger.sqlite3]."),
    no_ledger: bool = typer.Option(False, "--no-ledger", help="Run without the item ledger."),
    metrics_port: int = typer.Option(None, "--metrics-port", min=0, max=65535,
                                     help="Serve Prometheus metrics on 127.0.0.1:PORT."),
    no_servo: bool = typer.Option(False, "--no-servo", help="Connect the conveyor and I/O only."),
    plant_speed: float = typer.Option(1.0, "--plant-speed", min=0.1, max=20.0,
                                      help="Simulated plant only: its clock rate (cellctl sim serve --speed K)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the recognition's genetic algorithm."),
    period_s: float = typer.Option(0.02, "--period", min=0.001, max=1.0, help="Supervisor loop period, s."),
    log_level: str = typer.Option("info", "--log-level", help="debug, info, warning or error."),
) -> None:
    """Run the cell controller service until SIGTERM (exit 0 after a controlled stop)."""
    from cellctl.daemon.service import DEFAULT_LEDGER, DEFAULT_SOCKET, DaemonOptions, run
    from cellctl.errors import ConfigError

    if log_level.lower() not in ("debug", "info", "warning", "error"):
        raise ConfigError(f"--log-level: {log_level!r} is not one of debug, info, warning, error")
    from cellctl.plant.link import start_plant_link

    options = DaemonOptions(
        plant_link=start_plant_link,
        config=config,
        dry_run=dry_run,
        socket_path=Path(socket_path or os.environ.get("CELLCTL_SOCKET") or DEFAULT_SOCKET),
        audit_path=audit,
        ledger_path=None if no_ledger else (ledger or Path(DEFAULT_LEDGER)),
        ledger_from_config=ledger is None and not no_ledger and config is not None,
        servo=not no_servo,
        metrics_port=metrics_port,
        plant_speed=plant_speed,
        seed=seed,
        period_s=period_s,
        log_level=log_level.lower(),
    )
    raise typer.Exit(run(options))


def register(app: typer.Typer) -> None:
    app.command("daemon")(daemon)
