"""``cellctl config check FILE``: validate a configuration file."""

from __future__ import annotations

from pathlib import Path

import typer

from cellctl.cli.common import console, emit_json
from cellctl.config.loader import load_yaml

config_app = typer.Typer(help="Check configuration files.", no_args_is_help=True)


@config_app.command("check")
def check(
    file: Path = typer.Argument(..., help="A cameras.yaml or a cell configuration file."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Validate FILE; on error, name the first wrong key and what is allowed."""
    from cellctl.config.cameras import CamerasConfig
    from cellctl.config.loader import model_from_data

    data = load_yaml(file)  # bounded: a device or a 2 GB file is refused from its size
    kind = "cameras" if isinstance(data, dict) and {"model", "left", "right"} & set(data) else "cell"
    if kind == "cameras":
        model_from_data(data, CamerasConfig, source=str(file))
    else:
        from cellctl.config.cell import load_cell_config
        from cellctl.errors import ConfigError

        if not file.is_file():  # read again below, with the files it names relative to its folder
            raise ConfigError(f"{file}: not a regular file; a cell configuration is checked from its file")
        load_cell_config(file)
        from cellctl.plant.settings import plant_sections

        plant_sections(data, source=str(file))  # the mqtt:/opcua: sections (docs/plant.md)
    if json_out:
        emit_json({"ok": True, "file": str(file), "kind": kind})
    else:
        console.print(f"{file}: ok ({kind} configuration)")


def register(app: typer.Typer) -> None:
    app.add_typer(config_app, name="config")
