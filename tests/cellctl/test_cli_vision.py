"""The vision commands of shared/spec/vision-contract.md, run in-process through cellctl.cli.main."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from cellctl.cli import main
from tests.cellctl.cli_run import run

REPO = Path(__file__).resolve().parents[2]
CAMERAS = str(REPO / "config" / "cameras.yaml")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from cellctl.config.cameras import load_cameras
    from sim_backends.demo import make_case
    from sim_backends.scene import benchmark_items

    cams = load_cameras(CAMERAS)
    item = benchmark_items()[2]
    case = make_case(cams, item, seed=9)
    empty = make_case(cams, item, seed=9, pick_item=None)
    folder = tmp_path_factory.mktemp("vision_cli")
    for name, image in (("bg", case.background), ("cloth", case.photo), ("L", case.left), ("R", case.right),
                        ("eL", empty.left), ("eR", empty.right)):
        cv2.imwrite(str(folder / f"{name}.png"), image)
    (folder / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n not an image")
    return folder, case


@pytest.fixture(scope="module")
def model_path(files):
    folder, _ = files
    path = folder / "model.npz"
    main_args = ["model", "build", "--cameras", CAMERAS, "--background", str(folder / "bg.png"),
                 "--image", str(folder / "cloth.png"), "--out", str(path), "--json"]
    try:
        main(main_args)
    except SystemExit as exit_:  # pragma: no cover - a failure shows in the tests below
        assert exit_.code == 0
    return path


def test_model_build_json(capsys, files):
    folder, _ = files
    code, out, _ = run(capsys, "model", "build", "--cameras", CAMERAS, "--background", str(folder / "bg.png"),
                       "--image", str(folder / "cloth.png"), "--out", str(folder / "m2.npz"), "--json")
    assert code == 0
    summary = json.loads(out.strip().splitlines()[-1])
    assert {"origin_px", "n_inner", "n_outer", "background_hue_deg"} <= set(summary)
    assert len(summary["origin_px"]) == 2 and summary["n_inner"] > 100 and summary["n_outer"] > 50
    assert 80 < summary["background_hue_deg"] < 160  # the belt is green
    assert (folder / "m2.npz").exists()


def test_recognize_one_pair_json_and_overlay(capsys, files, model_path):
    folder, case = files
    from cellctl.vision.photomodel import PhotoModel

    overlay = folder / "overlay.png"
    code, out, _ = run(capsys, "recognize", "--cameras", CAMERAS, "--model", str(model_path),
                       "--left", str(folder / "L.png"), "--right", str(folder / "R.png"), "--seed", "3",
                       "--json", "--overlay", str(overlay))
    assert code == 0
    row = json.loads(out.strip().splitlines()[-1])
    for key in ("x_mm", "y_mm", "z_mm", "theta_deg", "fitness", "found", "elapsed_ms", "generations"):
        assert key in row
    truth = case.truth(PhotoModel.load(model_path).origin_px)
    assert row["found"] is True
    assert abs(row["x_mm"] - truth[0]) < 3 and abs(row["y_mm"] - truth[1]) < 3 and abs(row["z_mm"] - truth[2]) < 6
    picture = cv2.imread(str(overlay))
    assert picture.shape == (480, 1280, 3)


def test_batch_keeps_order_and_survives_a_missing_image(capsys, files, model_path):
    folder, _ = files
    pairs = folder / "pairs.jsonl"
    lines = [{"id": "p1", "left": str(folder / "L.png"), "right": str(folder / "R.png")},
             {"id": "gone", "left": str(folder / "missing.png"), "right": str(folder / "R.png")},
             {"id": "broken", "left": str(folder / "broken.png"), "right": str(folder / "R.png")},
             {"id": "empty", "left": "eL.png", "right": "eR.png"}]  # relative to the pairs file
    pairs.write_text("\n".join(json.dumps(line) for line in lines) + "\nnot json\n")
    code, out, err = run(capsys, "recognize", "--cameras", CAMERAS, "--model", str(model_path),
                         "--pairs", str(pairs), "--json")
    assert code == 2 and "3 of 5 pairs failed (first: gone:" in err  # every row out, then the exit code
    rows = [json.loads(line) for line in out.strip().splitlines()]
    assert [r["id"] for r in rows] == ["p1", "gone", "broken", "empty", "line 5"]
    assert rows[0]["found"] is True and rows[3]["found"] is False
    assert "missing.png" in rows[1]["error"] and "not found" in rows[1]["error"]
    assert "not a readable image" in rows[2]["error"]
    assert "not valid JSON" in rows[4]["error"]


@pytest.mark.parametrize("problem", ["bad_cameras", "missing_image", "wrong_version", "no_pair"])
def test_bad_inputs_exit_2_with_one_line(capsys, files, model_path, tmp_path, problem, monkeypatch):
    folder, _ = files
    args = ["recognize", "--cameras", CAMERAS, "--model", str(model_path),
            "--left", str(folder / "L.png"), "--right", str(folder / "R.png")]
    if problem == "bad_cameras":
        import yaml

        data = yaml.safe_load(Path(CAMERAS).read_text())
        data["model"]["K"] = data["model"]["K"][:2]  # not 3x3
        (tmp_path / "cams.yaml").write_text(yaml.safe_dump(data))
        args[2], expected = str(tmp_path / "cams.yaml"), "model.K"
    elif problem == "missing_image":
        args[6], expected = str(folder / "nowhere.png"), "nowhere.png: file not found"
    elif problem == "wrong_version":
        import cellctl.vision.model_file as pm
        from cellctl.vision.photomodel import PhotoModel

        model = PhotoModel.load(model_path)
        monkeypatch.setattr(pm, "FORMAT_VERSION", 99)
        model.save(tmp_path / "v99.npz")
        monkeypatch.undo()
        args[4], expected = str(tmp_path / "v99.npz"), "format version 99"
    else:
        args, expected = args[:5], "give --left and --right, or --pairs"
    code, out, err = run(capsys, *args)
    assert code == 2
    assert expected in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_plot_fitness_writes_a_picture(capsys, files, model_path):
    folder, _ = files
    out_png = folder / "fitness.png"
    code, out, _ = run(capsys, "plot", "fitness", "--cameras", CAMERAS, "--model", str(model_path),
                       "--left", str(folder / "L.png"), "--right", str(folder / "R.png"),
                       "--out", str(out_png), "--json")
    assert code == 0
    summary = json.loads(out.strip().splitlines()[-1])
    # The x–y peak of Eq. 5 lies near the found pose.
    assert abs(summary["xy_peak_mm"][0] - summary["x_mm"]) < 5 and abs(summary["xy_peak_mm"][1] - summary["y_mm"]) < 5
    assert cv2.imread(str(out_png)).shape == (520, 1100, 3)


def test_demo_prints_errors_and_the_empty_belt_check(capsys):
    code, out, _ = run(capsys, "demo", "--items", "1", "--json")
    assert code == 0
    row = json.loads(out.strip().splitlines()[-1])
    assert row["cloth"] == "No.1" and row["found"] is True and row["found_on_empty_belt"] is False
    assert max(abs(e) for e in row["error_mm_deg"]) < 5.0
