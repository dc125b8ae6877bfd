"""``cellctl sim …``: the simulated cell.

``cellctl sim serve --config config/cell.sim.yaml [--speed K] [--faults FILE]``
starts every simulated device, prints one JSON line naming their URLs and runs
until SIGTERM/SIGINT.  ``cellctl sim up`` starts ``sim serve`` and the daemon
on it (the way to try the cell with the operator commands); ``cellctl sim
feed`` puts items on its belt.  The simulation lives in :mod:`sim_backends`, which
production code never imports: it is loaded by its "module:function" string,
so a missing optional package names the ``sim`` extra.
"""

from __future__ import annotations

import math
from pathlib import Path

import typer

from cellctl.errors import CONFIG_ERRORS, ConfigError
from drivers.registry import load_object

SERVE_TARGET = "sim_backends.serve:serve"
RUN_TARGET = "sim_backends.run:run_simulation"
RUN_OPTIONS = "sim_backends.run:RunOptions"
SOAK_TARGET = "sim_backends.soak:run_soak"
SOAK_OPTIONS = "sim_backends.soak:SoakOptions"
SOAK_PROFILE = "sim_backends.soak:get_profile"
UP_TARGET = "sim_backends.up:up"
UP_OPTIONS = "sim_backends.up:UpOptions"
FEED_TARGET = "sim_backends.up:feed"

sim_app = typer.Typer(help="Run the simulated cell.", no_args_is_help=True)


@sim_app.command("serve")
def serve(
    config: Path = typer.Option(Path("config/cell.sim.yaml"), "--config", "-c", help="The simulated cell's configuration."),
    speed: float = typer.Option(None, "--speed", help="Plant clock K times real time (default: sim.speed of the config)."),
    faults: Path = typer.Option(None, "--faults", help="YAML list of faults active from start-up."),
) -> None:
    """Start all simulated devices; print one JSON line of their URLs; run until SIGTERM/SIGINT.

    Inject faults at run time with POST {"kind": ..., "target": ..., "duration_s": ...}
    to the printed faults_url; DELETE faults_url?kind=K clears them.
    """
    if speed is not None and not (math.isfinite(speed) and speed > 0):
        raise typer.BadParameter(f"--speed: must be a positive number, got {speed}")
    if not config.is_file():
        raise ConfigError(f"{config}: file not found")
    run = load_object(SERVE_TARGET)
    raise typer.Exit(run(config, speed=speed, faults_path=faults))


@sim_app.command("run")
def run(
    items: int = typer.Option(12, "--items", "-n", help="How many items to put through (the 12 cloths of Table 1 in turn)."),
    seed: int = typer.Option(0, "--seed", help="Scene, placement and GA seed."),
    speed: float = typer.Option(1.0, "--speed", help="Plant clock K times real time."),
    lux: float = typer.Option(None, "--lux", help="Illuminance of the cell (default: sim.lighting.lux of the config)."),
    config: Path = typer.Option(Path("config/cell.sim.yaml"), "--config", "-c", help="The simulated cell's configuration."),
    out: Path = typer.Option(None, "--out", help="Folder for the ledger, photos and logs (default: a new temporary folder)."),
    wrong: str = typer.Option("", "--wrong-items", help="Comma-separated item numbers (1-based) swapped for another cloth after their model photo."),
    json_out: bool = typer.Option(False, "--json", help="Last line of stdout: one JSON object with the run's figures."),
) -> None:
    """Start the simulated devices, run Production until N items are through, print per-item results.

    Exit code 0 only when every item went where it belongs (own box; a wrong item to the reject lane).
    """
    from cellctl.cli.common import console, emit_json

    if items < 1:
        raise typer.BadParameter(f"--items: must be at least 1, got {items}")
    if not (math.isfinite(speed) and speed > 0):
        raise typer.BadParameter(f"--speed: must be a positive number, got {speed}")
    if lux is not None and not (math.isfinite(lux) and 10 <= lux <= 5000):
        raise typer.BadParameter(f"--lux: must be in [10, 5000] lx, got {lux}")
    try:
        wrong_items = tuple(int(v) for v in wrong.split(",") if v.strip())
    except ValueError:
        raise typer.BadParameter(f"--wrong-items: expected comma-separated item numbers, got {wrong!r}") from None
    if any(not 1 <= n <= items for n in wrong_items):
        raise typer.BadParameter(f"--wrong-items: item numbers must be in 1..{items}, got {wrong!r}")
    if not config.is_file():
        raise ConfigError(f"{config}: file not found")
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    options = load_object(RUN_OPTIONS)(config=config, items=items, seed=seed, speed=speed, lux=lux, out=out,
                                       wrong_items=wrong_items)
    run_simulation = load_object(RUN_TARGET)
    err_console = Console(stderr=True)
    with Progress(TextColumn("[bold]sim run"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.description}"),
                  TimeElapsedColumn(), console=err_console, transient=False) as bar:
        task = bar.add_task("starting", total=items)

        def progress(done: int, total: int, state: str) -> None:
            bar.update(task, completed=done, description=state)
            if not err_console.is_terminal:  # no live bar in a log: one line per update instead
                err_console.print(f"sim run: {done}/{total} {state}")

        report = run_simulation(options, progress=progress)
    summary = report.summary()
    console.print(_run_table(report, summary, items, speed))
    console.print(f"placed correctly {summary['placed_correctly']}/{summary['items']}, rejected {summary['rejected']}, "
                  f"lost {summary['lost']}, duplicated {summary['duplicated']}; max pick error "
                  f"{summary['max_pick_error_mm']} mm / {summary['max_pick_theta_error_deg']} deg; "
                  f"{summary['items_per_hour_plant']} items/h (plant); ledger {summary['ledger']}")
    if report.error:
        console.print(f"[red]{report.error}[/red]")
    if json_out:
        emit_json(summary)
    raise typer.Exit(0 if summary["all_where_they_belong"] else 1)


def _run_table(report, summary: dict, items: int, speed: float):
    """One row per item; cells wrap at the console's width (80 columns in a pipe), never cut."""
    from cellctl.cli.common import folding_table

    table = folding_table(
        f"sim run: {items} items, {summary['lux']:.0f} lx, K = {speed:g} (pick = world frame, pad centre)",
        ("#", "cloth", "ledger", "box", "plant", "recognized x, y, θ", "truth x, y, turn", "err mm", "err °",
         "cycle s (plant)"), justify="right")
    for i in report.items:
        plant = f"{i.plant_state}" + (f" {i.plant_box + 1:02d}" if i.plant_box is not None else "")
        mark = "" if i.ok else "[red]✗[/red] "
        table.add_row(
            str(i.number), f"No.{i.cloth + 1}", mark + (i.ledger_state or "missing"), i.ledger_box or "-", plant,
            ", ".join(f"{v:.1f}" for v in i.recognized_world) if i.recognized_world else "-",
            ", ".join(f"{v:.1f}" for v in i.truth_world) if i.truth_world else "-",
            f"{i.pick_error_mm:.1f}" if i.pick_error_mm is not None else "-",
            f"{i.pick_theta_error_deg:+.1f}" if i.pick_theta_error_deg is not None else "-",
            f"{i.cycle_time_plant_s:.1f}" if i.cycle_time_plant_s is not None else "-",
        )
    return table


@sim_app.command("soak")
def soak(
    items: int = typer.Option(None, "--items", "-n", help="How many items (default: the profile's); faults scale with them."),
    faults: str = typer.Option("ci", "--faults", help="Fault profile: ci (a few minutes), full (500 items, >= 200 faults) or none (no injected fault)."),
    seed: int = typer.Option(0, "--seed", help="Fault plan, feeding and scene seed."),
    speed: float = typer.Option(None, "--speed", help="Plant clock K times real time (default: the profile's)."),
    config: Path = typer.Option(Path("config/cell.sim.yaml"), "--config", "-c", help="The simulated cell's configuration."),
    out: Path = typer.Option(None, "--out", help="Folder for report.json, ledgers and logs (default: a new temporary folder)."),
    json_out: bool = typer.Option(False, "--json", help="Last line of stdout: one JSON object with the soak's figures."),
) -> None:
    """The whole simulated cell (simulator and daemon in their own processes) for N items under random faults.

    Progress on stderr; report.json in --out is rewritten as the soak goes.  Exit code 0 when nothing was
    lost or duplicated, no safety violation happened and every item is accounted for; 1 otherwise.
    """
    from cellctl.cli.common import console, emit_json

    if items is not None and items < 1:
        raise typer.BadParameter(f"--items: must be at least 1, got {items}")
    if speed is not None and not (math.isfinite(speed) and 0 < speed <= 20):
        raise typer.BadParameter(f"--speed: must be in (0, 20], got {speed}")
    try:
        load_object(SOAK_PROFILE)(faults)
    except CONFIG_ERRORS as err:
        raise typer.BadParameter(str(err)) from None
    if not config.is_file():
        raise ConfigError(f"{config}: file not found")
    options = load_object(SOAK_OPTIONS)(profile=faults, items=items, seed=seed, speed=speed, out=out, config=config)
    import sys

    def progress(text: str) -> None:  # plain lines: a soak's stderr goes to a log
        print(text, file=sys.stderr, flush=True)

    try:
        report = load_object(SOAK_TARGET)(options, progress=progress)
    except KeyboardInterrupt:
        console.print("sim soak interrupted; report.json in the folder printed at the start holds what was done")
        raise typer.Exit(1) from None
    summary = report["summary"]
    from rich.table import Table

    table = Table(title=f"sim soak: profile {faults}, {summary['items']} items, K = {summary['speed']:g}")
    table.add_column("figure")
    table.add_column("value", justify="right")
    for key in ("items", "placed_correctly", "rejected", "flagged_for_attention", "lost", "duplicated",
                "faults_total", "recovered_automatically", "needed_operator_reset", "operator_planned",
                "daemon_kills", "box_changes", "safety_violations", "real_time_s", "plant_time_s"):
        table.add_row(key, str(summary.get(key)))
    console.print(table)
    console.print("faults injected: " + ", ".join(f"{k} {v}" for k, v in summary["faults_injected"].items()))
    console.print(f"report: {summary['folder']}/report.json")
    if not summary["ok"]:
        console.print("[red]soak failed: " + "; ".join(summary["failures"][:5]) + "[/red]")
    if json_out:
        emit_json(summary)
    raise typer.Exit(0 if summary["ok"] else 1)


@sim_app.command("up")
def up(
    config: Path = typer.Option(Path("config/cell.sim.yaml"), "--config", "-c", help="The simulated cell's configuration."),
    state_dir: Path = typer.Option(None, "--state-dir", help="Folder for the socket, ledger, photos and logs (default: a new temporary folder)."),
    speed: float = typer.Option(1.0, "--speed", help="Plant clock K times real time."),
    feed_items: int = typer.Option(0, "--feed", help="Put N items on the belt, one at a time as the running cell takes them."),
    json_out: bool = typer.Option(False, "--json", help="Only the JSON line on stdout (no progress on stderr)."),
    mqtt: str = typer.Option(None, "--mqtt", help="Broker URL of the daemon's mqtt: section (docs/plant.md)."),
    opcua: str = typer.Option(None, "--opcua", help="OPC UA endpoint of the daemon's opcua: section (cell K: port + K - 1)."),
    cells: int = typer.Option(1, "--cells", help="Run N simulated cells side by side (folders STATE_DIR/<cell id>)."),
    site: str = typer.Option("sim", "--site", help="Site name of the cells' topics (cellctl/<site>/<cell>/...)."),
    cell_id: str = typer.Option(None, "--cell-id", help="The cell's id (several: NAME-1 ... NAME-N; default cell-1 ...)."),
    restart: bool = typer.Option(False, "--restart", help="Start a daemon that died again instead of ending."),
    camera_error: str = typer.Option("none", "--camera-error",
                                     help="The simulated cameras' calibration error: none, realistic or a seed."),
) -> None:
    """The simulated devices and the daemon on them, each in its own process, until SIGTERM/SIGINT.

    Prints one JSON line (socket, ledger, conveyor, io, servo, cameras, state_dir, logs) once the daemon
    answers; then every operator command works with --socket SOCKET or CELLCTL_SOCKET=SOCKET.
    Exit code 0 after SIGTERM/SIGINT (daemon stopped under control, devices closed); 1 when a process died.
    """
    import json
    import sys

    if not (math.isfinite(speed) and 0 < speed <= 20):
        raise typer.BadParameter(f"--speed: must be in (0, 20], got {speed}")
    if feed_items < 0:
        raise typer.BadParameter(f"--feed: must be 0 or more, got {feed_items}")
    if not config.is_file():
        raise ConfigError(f"{config}: file not found")
    if not (camera_error in ("none", "realistic") or camera_error.isdigit()):
        raise typer.BadParameter(f"--camera-error: must be none, realistic or a seed (an integer >= 0), "
                                 f"got {camera_error!r}")

    def emit(line: dict) -> None:
        sys.stdout.write(json.dumps(line) + "\n")
        sys.stdout.flush()
        if not json_out:
            socket = line["socket"] if "socket" in line else line["cells"][0]["socket"]
            print(f"sim up: ready; try `CELLCTL_SOCKET={socket} cellctl status`; Ctrl-C stops",
                  file=sys.stderr, flush=True)

    def say(text: str) -> None:
        if not json_out:
            print(text, file=sys.stderr, flush=True)

    options = load_object(UP_OPTIONS)(config=config, state_dir=state_dir, speed=speed, feed=feed_items, mqtt=mqtt,
                                      opcua=opcua, cells=cells, site=site, cell_id=cell_id, restart=restart,
                                      camera_error=camera_error)
    raise typer.Exit(load_object(UP_TARGET)(options, emit, say))


@sim_app.command("feed")
def feed(
    state_dir: Path = typer.Option(..., "--state-dir", help="The --state-dir of the running `cellctl sim up`."),
    items: int = typer.Option(1, "--items", "-n", help="How many items to put on the belt."),
) -> None:
    """Put N items on the belt of a running `cellctl sim up`, one at a time as the cell takes them.

    Returns once the last one is on the belt (Ctrl-C stops feeding)."""
    if items < 1:
        raise typer.BadParameter(f"--items: must be at least 1, got {items}")
    from cellctl.cli.common import console

    try:
        fed = load_object(FEED_TARGET)(state_dir, items, progress=lambda item: console.print(f"fed {item}"))
    except KeyboardInterrupt:
        raise typer.Exit(1) from None
    console.print(f"{len(fed)} item(s) on the belt")


def register(app: typer.Typer) -> None:
    app.add_typer(sim_app, name="sim")
