"""The operator's commands against the REAL daemon (``cellctl daemon --dry-run``
on a copy of config/cell.sim.yaml in a temporary folder, so the site file it
writes stays there): exit codes, a continuous jog that did not move, teaching
with the old value in the audit log, items asked of the daemon, the status
an operator reads."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
import yaml

from cellctl.ledger import Ledger
from tests.cellctl.daemon.conftest import PYTHON, REPO, Daemon

pytestmark = pytest.mark.timeout(120)


def dry_run_cell(folder: Path) -> Path:
    """config/cell.sim.yaml in ``folder`` with its files named by absolute paths."""
    config_dir = REPO / "config"
    cell = yaml.safe_load((config_dir / "cell.sim.yaml").read_text())
    cell["arm_file"] = str(config_dir / cell["arm_file"])
    cell["cameras"]["calibration"] = str(config_dir / cell["cameras"]["calibration"])
    path = folder / "cell.yaml"
    path.write_text(yaml.safe_dump(cell, sort_keys=False))
    return path


@pytest.fixture
def site_daemon(tmp_path, socket_folder):
    (tmp_path / "cell").mkdir()
    config = dry_run_cell(tmp_path / "cell")
    with Ledger.open(tmp_path / "ledger.sqlite") as book:  # items for `cellctl items` to list
        book.add_item("item-" + "0123456789abcdef" * 4)
        book.add_item("item-short")
    running = Daemon(tmp_path, socket_folder, config=config)
    yield running
    running.stop()


def _ok(result) -> str:
    assert result.returncode == 0, f"exit {result.returncode}: {result.stdout}{result.stderr}"
    return result.stdout


def test_exit_codes_of_the_table(site_daemon):
    # 0 done
    _ok(site_daemon.cli("mode", "maintenance"))
    # 1 refused: Start is not valid in Maintenance from Stopped
    refused = site_daemon.cli("start", "--no-wait")
    assert refused.returncode == 1, refused.stderr
    # 2 bad input: an unknown joint (the daemon's answer), an out-of-range step (the CLI's own check)
    unknown = site_daemon.cli("jog", "joint", "J9", "5")
    assert unknown.returncode == 2, unknown.stderr
    assert unknown.stderr.strip().splitlines() == [
        "cellctl: error: unknown joint 'J9'; joints are S1, S2, S3, E1, E2, W1, W2"]
    too_far = site_daemon.cli("jog", "joint", "S1", "45")
    assert too_far.returncode == 2
    assert too_far.stderr.strip() == "cellctl: error: jog joint: STEP_DEG must be within ±30 deg, got 45"
    assert "Input should be" not in too_far.stderr
    # 3 no daemon
    gone = site_daemon.cli("status", env_socket=str(site_daemon.socket_path) + ".none")
    assert gone.returncode == 3 and "no daemon at" in gone.stderr


def test_a_continuous_jog_that_did_not_move_exits_1_with_the_reason(site_daemon):
    _ok(site_daemon.cli("mode", "maintenance"))
    # The dry run's continuous jog moves no joint: the CLI must not call it done.
    result = site_daemon.cli("jog", "joint", "S2", "--continuous", "5", "--for", "0.3", "--json")
    assert result.returncode == 1, result.stdout + result.stderr
    line = json.loads(result.stdout.strip().splitlines()[-1])
    assert line["outcome"] == "failed" and line["moved_deg"] == 0.0
    assert "cellctl: error: jog S2 did not move (+0.00 deg)" in result.stderr


def test_teach_stores_the_posture_in_the_site_file_and_audits_the_old_value(site_daemon, tmp_path):
    site = tmp_path / "cell" / "site.yaml"
    refused = site_daemon.cli("teach", "home")  # Production mode: refused
    assert refused.returncode == 1 and "unit mode Production" in refused.stderr
    _ok(site_daemon.cli("mode", "maintenance"))
    not_homed = site_daemon.cli("teach", "home")
    assert not_homed.returncode == 1 and "joints not homed" in not_homed.stderr and not site.exists()
    _ok(site_daemon.cli("home", "--all"))
    _ok(site_daemon.cli("jog", "joint", "S1", "5"))
    first = json.loads(_ok(site_daemon.cli("teach", "home", "--json")).splitlines()[-1])
    assert first["old"] is None and first["new"]["S1"] == 5.0 and first["site_file"] == str(site)
    _ok(site_daemon.cli("jog", "joint", "S1", "-2.5"))
    text = _ok(site_daemon.cli("teach", "home"))
    assert "Taught home: S1 +2.50" in text and "replaces S1 +5.00" in text
    stored = yaml.safe_load(site.read_text())["postures"]["home"]["joints_deg"]
    assert stored["S1"] == 2.5 and set(stored) == {"S1", "S2", "S3", "E1", "E2", "W1", "W2"}
    records = [json.loads(line) for line in site_daemon.audit_path.read_text().splitlines()]
    taught = [r for r in records if r["command"].get("cmd") == "teach" and r["outcome"] == "accepted"]
    assert [r["command"]["old"] and r["command"]["old"]["S1"] for r in taught] == [None, 5.0]
    assert taught[-1]["command"]["new"]["S1"] == 2.5
    bad_name = site_daemon.cli("teach", "../etc")
    assert bad_name.returncode == 2


def test_a_site_file_outside_the_limits_stops_the_daemon_at_start_up(tmp_path, socket_folder):
    config = dry_run_cell(tmp_path)
    (tmp_path / "site.yaml").write_text(yaml.safe_dump({"postures": {"home": {"joints_deg": {
        "S1": 0.0, "S2": 0.0, "S3": 0.0, "E1": 0.0, "E2": 0.0, "W1": 170.0, "W2": 0.0}}}}))
    result = subprocess.run(
        [PYTHON, "-m", "cellctl", "daemon", "--dry-run", "--config", str(config), "--socket",
         str(socket_folder / "control.sock"), "--audit", str(tmp_path / "audit.jsonl"), "--ledger",
         str(tmp_path / "ledger.sqlite")], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stdout + result.stderr
    assert f"{tmp_path / 'site.yaml'}: posture 'home': W1 = 170.00 deg is outside its limits [-165, 165] deg" in (
        result.stdout + result.stderr)
    assert "Traceback" not in result.stdout + result.stderr


def test_items_asks_the_daemon_and_the_table_wraps_instead_of_cutting(site_daemon):
    lines = _ok(site_daemon.cli("items", "--json")).splitlines()
    ids = [json.loads(line)["item_id"] for line in lines]
    long_id = "item-" + "0123456789abcdef" * 4
    assert ids == [long_id, "item-short"]
    table = _ok(site_daemon.cli("items"))  # not a terminal: rich lays it out in 80 columns
    assert "…" not in table and max(len(line) for line in table.splitlines()) <= 80
    first_column = "".join(row.split("│")[1].strip() for row in table.splitlines() if row.count("│") > 2)
    assert long_id in first_column


def test_status_shows_the_joints_in_degrees_and_the_help_its_socket_and_exit_codes(site_daemon):
    _ok(site_daemon.cli("mode", "maintenance"))
    _ok(site_daemon.cli("jog", "joint", "W1", "-7.5"))
    text = _ok(site_daemon.cli("status"))
    assert "joints (deg)" in text and "W1 -7.50" in text
    status = json.loads(_ok(site_daemon.cli("status", "--json")))
    assert status["joints_deg"]["W1"] == -7.5 and status["motion_error"] == ""
