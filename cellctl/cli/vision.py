"""Vision commands of the contract (``shared/spec/vision-contract.md``):

``cellctl model build``, ``cellctl recognize`` (one pair or ``--pairs``) and
``cellctl plot fitness``.  With ``--json`` stdout carries only JSON lines; the
human table goes to stderr then.  Bad inputs raise InputError/ConfigError, which
``cellctl.cli.main`` prints as one line with exit code 2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from cellctl.cli.common import console, emit_json, err_console, write_image
from cellctl.errors import InputError

model_app = typer.Typer(help="Photo models of items (cloth paper §3.2).", no_args_is_help=True)
plot_app = typer.Typer(help="Diagnostic pictures.", no_args_is_help=True)


def _load_model(path: Path):
    """The photo model at ``path``, its size (and its members' unpacked sizes)
    checked before numpy reads it: a 2 GB file or a zip bomb is refused."""
    import zipfile

    from cellctl.filelimits import MAX_MODEL_BYTES, MAX_MODEL_UNPACKED_BYTES, check_size
    from cellctl.vision.photomodel import PhotoModel

    check_size(path, MAX_MODEL_BYTES, what="photo model")
    try:
        with zipfile.ZipFile(path) as archive:
            unpacked = sum(member.file_size for member in archive.infolist())
    except (zipfile.BadZipFile, OSError, ValueError):
        unpacked = 0  # not a zip: PhotoModel.load says what it is
    if unpacked > MAX_MODEL_UNPACKED_BYTES:
        raise InputError(f"photo model {path}: unpacks to {unpacked} bytes, more than the "
                         f"{MAX_MODEL_UNPACKED_BYTES} this reads; refused")
    return PhotoModel.load(path)


@model_app.command("build")
def model_build(
    cameras: Path = typer.Option(..., "--cameras", help="cameras.yaml of the vision contract."),
    background: Path = typer.Option(..., "--background", help="Model camera photo of the empty belt."),
    image: Path = typer.Option(..., "--image", help="Model camera photo of the item."),
    out: Path = typer.Option(..., "--out", help="Photo model file to write (.npz)."),
    thickness_mm: float = typer.Option(20.0, "--nominal-thickness-mm", help="Assumed item thickness (unknown; searched later)."),
    json_out: bool = typer.Option(False, "--json", help="Last stdout line: one JSON object."),
) -> None:
    """Build the photo model (S_in, S_out, hues) from the entry camera's two photos."""
    from cellctl.config.cameras import load_cameras
    from cellctl.vision.camera import PinholeCamera
    from cellctl.vision.io import read_image
    from cellctl.vision.photomodel import ModelBuildSettings, build_photo_model

    cams = load_cameras(cameras)
    bg = read_image(background, "background photo")
    item = read_image(image, "item photo")
    if not (0.0 <= thickness_mm < cams.model.belt_distance_mm):
        raise InputError(f"--nominal-thickness-mm must be in [0, belt_distance_mm), got {thickness_mm}")
    model = build_photo_model(
        bg, item, PinholeCamera.from_config(cams.model), cams.model.belt_distance_mm,
        ModelBuildSettings(nominal_thickness_mm=thickness_mm),
    )
    try:
        model.save(out)
    except OSError as err:
        raise InputError(f"{out}: cannot write the model ({err.strerror or err})") from err
    summary = {"model": str(out), **model.summary()}
    if json_out:
        emit_json(summary)
    else:
        console.print(
            f"{out}: {summary['n_inner']} inner and {summary['n_outer']} outer dots, origin_px "
            f"({summary['origin_px'][0]:.1f}, {summary['origin_px'][1]:.1f}), background hue "
            f"{summary['background_hue_deg']:.1f} deg"
        )


def _print_table(rows: list[dict]) -> None:
    from rich.table import Table

    table = Table(title="recognition")
    for column in ("id", "x_mm", "y_mm", "z_mm", "theta_deg", "fitness", "found", "elapsed_ms", "generations"):
        table.add_column(column, justify="right")
    for row in rows:
        if "error" in row:
            table.add_row(str(row.get("id", "")), *["-"] * 8)
            continue
        table.add_row(
            str(row.get("id", "")), f"{row['x_mm']:.2f}", f"{row['y_mm']:.2f}", f"{row['z_mm']:.2f}",
            f"{row['theta_deg']:.2f}", f"{row['fitness']:.1f}", "yes" if row["found"] else "no",
            f"{row['elapsed_ms']:.1f}", str(row["generations"]),
        )
    console.print(table)
    for row in rows:
        if "error" in row:
            console.print(f"[red]{row.get('id', '')}: {row['error']}[/red]")


def recognize(
    cameras: Path = typer.Option(..., "--cameras", help="cameras.yaml of the vision contract."),
    model: Path = typer.Option(..., "--model", help="Photo model (.npz) from 'cellctl model build'."),
    left: Optional[Path] = typer.Option(None, "--left", help="Left hand-camera image."),
    right: Optional[Path] = typer.Option(None, "--right", help="Right hand-camera image."),
    pairs: Optional[Path] = typer.Option(None, "--pairs", help='JSONL, one {"id", "left", "right"} per line.'),
    seed: int = typer.Option(0, "--seed", help="Seed of the GA (same seed, same answer)."),
    json_out: bool = typer.Option(False, "--json", help="One JSON object per pair on its own line."),
    overlay_out: Optional[Path] = typer.Option(None, "--overlay", help="Draw the found model on both images into this PNG."),
) -> None:
    """Find the modelled item in stereo pairs: pose (x, y, z, θ) of Σ_M in Σ_H and found."""
    import cv2

    from cellctl.config.cameras import load_cameras
    from cellctl.vision.io import read_image, read_pairs
    from cellctl.vision.recognizer import Recognizer

    if pairs is None and (left is None or right is None):
        raise InputError("give --left and --right, or --pairs")
    if pairs is not None and (left is not None or right is not None):
        raise InputError("give either --left/--right or --pairs, not both")
    if pairs is not None and overlay_out is not None:
        raise InputError("--overlay draws one pair: use it with --left/--right")
    cams = load_cameras(cameras)
    recognizer = Recognizer(cams, _load_model(model))
    if pairs is None:
        left_image, right_image = read_image(left, "left image"), read_image(right, "right image")
        result = recognizer.recognize(left_image, right_image, seed=seed)
        row = result.as_dict()
        if overlay_out is not None:
            from cellctl.vision.draw import overlay

            picture = overlay(recognizer.scorer, left_image, right_image,
                              (result.x_mm, result.y_mm, result.z_mm, result.theta_deg), result.scale, result.found)
            write_image(overlay_out, picture)
        if json_out:
            emit_json(row)
        else:
            _print_table([row])
        return
    rows = []
    for entry in read_pairs(pairs):
        if "error" in entry:
            row = entry
        else:
            try:
                result = recognizer.recognize(
                    read_image(entry["left"], "left image"), read_image(entry["right"], "right image"), seed=seed
                )
                row = {"id": entry["id"], **result.as_dict()}
            except InputError as err:
                row = {"id": entry["id"], "error": str(err)}
            except cv2.error as err:  # an image OpenCV decodes but cannot process
                row = {"id": entry["id"], "error": f"OpenCV failed on this pair: {str(err).strip().splitlines()[-1]}"}
        if json_out:
            emit_json(row)
        rows.append(row)
    failed = [r for r in rows if "error" in r]
    if not json_out:
        _print_table(rows)
    else:
        err_console.print(f"{len(rows)} pairs, {len(failed)} with errors")
    if failed:  # every row is out (the contract's per-pair errors); the exit code says some failed
        raise InputError(f"{len(failed)} of {len(rows)} pairs failed (first: {failed[0].get('id', '')}: "
                         f"{failed[0]['error']})")


@plot_app.command("fitness")
def plot_fitness_command(
    cameras: Path = typer.Option(..., "--cameras"),
    model: Path = typer.Option(..., "--model"),
    left: Path = typer.Option(..., "--left"),
    right: Path = typer.Option(..., "--right"),
    out: Path = typer.Option(..., "--out", help="PNG to write."),
    seed: int = typer.Option(0, "--seed"),
    span_mm: float = typer.Option(40.0, "--span-mm", help="Half width of the x–y map around the found pose."),
    json_out: bool = typer.Option(False, "--json"),
) -> None:
    """Eq. 5 fitness over x–y and over θ around the found pose (cloth paper Figs. 13–14)."""
    from cellctl.config.cameras import load_cameras
    from cellctl.vision.draw import fitness_maps, plot_fitness
    from cellctl.vision.io import read_image
    from cellctl.vision.recognizer import Recognizer

    if not (0 < span_mm <= 500):
        raise InputError(f"--span-mm must be in (0, 500], got {span_mm}")
    cams = load_cameras(cameras)
    recognizer = Recognizer(cams, _load_model(model))
    left_image, right_image = read_image(left, "left image"), read_image(right, "right image")
    result = recognizer.recognize(left_image, right_image, seed=seed)
    pose = (result.x_mm, result.y_mm, result.z_mm, result.theta_deg)
    scorer = recognizer.ga_scorer
    features = scorer.features(left_image, right_image)
    maps = fitness_maps(scorer, features, pose, span_mm=span_mm)
    write_image(out, plot_fitness(maps, pose, title=f"{model.name}: found={result.found}"))
    peak = divmod(int(maps["xy"].argmax()), maps["xy"].shape[1])
    summary = {
        "out": str(out), **{k: round(v, 3) for k, v in zip(("x_mm", "y_mm", "z_mm", "theta_deg"), pose)},
        "found": result.found,
        "xy_peak_mm": [round(float(maps["x_mm"][peak[1]]), 2), round(float(maps["y_mm"][peak[0]]), 2)],
        "theta_peak_deg": round(float(maps["theta_deg"][int(maps["theta"].argmax())]), 2),
    }
    if json_out:
        emit_json(summary)
    else:
        console.print(f"{out}: fitness maps around x={pose[0]:.1f} y={pose[1]:.1f} z={pose[2]:.1f} theta={pose[3]:.1f}")


def register(app: typer.Typer) -> None:
    app.add_typer(model_app, name="model")
    app.add_typer(plot_app, name="plot")
    app.command("recognize")(recognize)
