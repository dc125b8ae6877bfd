"""`cellctl sim soak`: the fault plan, the accounting, the CLI's argument
errors, and ONE run of the `ci` profile (simulator and daemon in their own
processes, every fault kind injected, a daemon SIGKILLed and restarted)."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cellctl.cli import app
from cellctl.errors import ConfigError
from cellctl.ledger import Ledger
from sim_backends.soak import FAULT_KINDS, PROFILES, SoakOptions, classify, fault_matrix, get_profile, plan_faults, run_soak, summarize
from sim_backends.soak.schedule import counts_by_kind

REPO = Path(__file__).resolve().parents[2]


# -- the plan -----------------------------------------------------------------------


def test_the_none_profile_injects_nothing_at_any_size():
    assert plan_faults(get_profile("none"), seed=5) == []
    assert plan_faults(get_profile("none").scaled(7), seed=5) == []


@pytest.mark.parametrize("name", sorted(name for name, profile in PROFILES.items() if profile.faults))
def test_plan_is_seeded_covers_every_kind_and_stays_inside_the_run(name):
    profile = get_profile(name)
    plan = plan_faults(profile, seed=5)
    assert plan == plan_faults(profile, seed=5)
    assert plan != plan_faults(profile, seed=6)
    assert len(plan) == profile.faults
    counts = counts_by_kind(plan)
    assert min(counts.values()) >= profile.min_each, counts
    moments = [f.at_progress for f in plan]
    assert moments == sorted(moments) and 0 < moments[0] and moments[-1] < profile.items
    for fault in plan:
        low, high = profile.durations_s[fault.kind]
        assert low <= fault.duration_s <= high
        if fault.kind == "drive_fault":
            assert 1 <= fault.params["node"] <= 7
        if fault.kind.startswith("modbus_"):
            assert fault.params["target"] in ("conveyor", "io")


def test_full_profile_meets_the_issue_and_scales_with_items():
    full = get_profile("full")
    assert full.items == 500 and full.faults >= 200 and full.min_each >= 10
    smaller = full.scaled(100)
    assert smaller.items == 100 and smaller.faults >= len(FAULT_KINDS) * full.min_each
    assert min(counts_by_kind(plan_faults(smaller, seed=0)).values()) >= full.min_each


def test_unknown_profile_names_the_allowed_ones():
    with pytest.raises(ConfigError, match=r"unknown profile 'soft'; allowed: ci, full, none"):
        get_profile("soft")


# -- the accounting -------------------------------------------------------------------


def item(number, **changes):
    base = dict(number=number, plant_id=f"p{number}", shift=0, expected="box", ledger_id=f"i{number}",
                ledger_state="placed", ledger_box=f"box-{number:02d}", box_index=number - 1, reject_reason=None,
                attention_step=None, attention_reason=None, plant_state="in_box", plant_box=number - 1)
    return {**base, **changes}


def test_classify_agrees_only_when_ledger_and_plant_agree():
    assert classify(item(1))[0] == "placed"
    assert classify(item(1, expected="reject"))[0] == "wrong_item_placed"
    assert classify(item(1, plant_state="fallen", plant_box=None))[0] == "lost"
    assert classify(item(1, ledger_state="rejected", reject_reason="not found", plant_state="in_reject",
                         plant_box=None))[0] == "rejected"
    assert classify(item(1, ledger_state="rejected", reject_reason=None, plant_state="in_reject"))[0] == "lost"
    flagged = item(1, ledger_state="needs_attention", attention_step="place", attention_reason="vacuum lost",
                   plant_state="fallen", plant_box=None)
    assert classify(flagged)[0] == "flagged"
    assert classify({**flagged, "attention_reason": None})[0] == "lost"
    assert classify(item(1, ledger_id=None, ledger_state=None))[0] == "lost"
    assert classify(item(1, ledger_state="at_pick"))[0] == "lost"


def test_summary_counts_and_fails_on_a_loss_a_duplicate_or_a_violation():
    items = [item(1), item(2, ledger_state="needs_attention", attention_step="pick", attention_reason="x",
                           plant_state="removed_by_operator", plant_box=None),
             item(3, ledger_state="rejected", reject_reason="not found", plant_state="in_reject", plant_box=None)]
    faults = [{"kind": "estop", "fired_plant_s": 1.0, "outcome": "operator", "step": "pick"},
              {"kind": "modbus_drop", "fired_plant_s": 2.0, "outcome": "absorbed", "step": "index"},
              {"kind": "hold", "fired_plant_s": None, "outcome": None}]
    run = {"items_planned": 3, "operator_interventions": 1, "daemon_restarts": 0}
    clean = summarize(items, faults, extra_records=0, safety={"motion_while_estop_open": 0}, run=run)
    assert (clean["placed_correctly"], clean["flagged_for_attention"], clean["rejected"]) == (1, 1, 1)
    assert clean["lost"] == 0 and clean["duplicated"] == 0 and clean["ok"], clean["failures"]
    assert clean["faults_injected"]["estop"] == 1 and clean["faults_injected"]["hold"] == 0
    assert clean["faults_total"] == 2 and clean["recovered_automatically"] == 1 and clean["needed_operator_reset"] == 1
    twice = summarize(items + [item(4, plant_box=0, box_index=0)], faults, extra_records=0, safety={}, run=run)
    assert twice["duplicated"] == 1 and not twice["ok"]
    unsafe = summarize(items, faults, extra_records=0, safety={"position_outside_safe_volume": 2}, run=run)
    assert unsafe["safety_violations"] == 2 and not unsafe["ok"]
    short = summarize(items[:2], faults, extra_records=0, safety={}, run=run)
    assert not short["ok"] and "2 of 3 items accounted for" in short["failures"]


def test_fault_matrix_has_one_row_per_kind_and_step():
    faults = [{"kind": "estop", "step": "pick", "fired_plant_s": 1.0, "outcome": "operator", "item_outcome": "flagged",
               "state_path": ["Execute", "Aborted", "Execute"]},
              {"kind": "estop", "step": "pick", "fired_plant_s": 5.0, "outcome": "operator", "item_outcome": "placed",
               "state_path": ["Execute", "Aborted", "Execute"]},
              {"kind": "estop", "step": "index", "fired_plant_s": 9.0, "outcome": "operator", "item_outcome": None,
               "state_path": ["Execute", "Aborted", "Execute"]}]
    rows = {(r["kind"], r["step"]): r for r in fault_matrix(faults)}
    assert set(rows) == {("estop", "pick"), ("estop", "index")}
    assert rows[("estop", "pick")]["count"] == 2 and rows[("estop", "pick")]["operator"] == 2
    assert rows[("estop", "pick")]["items"] == {"flagged": 1, "placed": 1}
    assert rows[("estop", "pick")]["expected"]


# -- the CLI's argument errors ----------------------------------------------------------


@pytest.mark.parametrize("args, word", [(["--faults", "nightly"], "unknown profile"), (["--items", "0"], "--items"),
                                        (["--speed", "0"], "--speed")])
def test_cli_refuses_bad_arguments_with_exit_code_2(args, word):
    result = CliRunner().invoke(app, ["sim", "soak", *args])
    assert result.exit_code == 2 and word in result.output


# -- one run of the ci profile -------------------------------------------------------------


# The soak's own deadline for the ci profile is 600 + 10 × 120 / 4 = 900 s real (runner._run);
# pytest's is above it, so a slow machine gets the soak's report ("soak timed out after …")
# rather than a bare pytest-timeout (the ci soak takes about 4 min alone, 10+ beside another soak).
SOAK_TIMEOUT_S = 1200


@pytest.fixture(scope="module")
def ci_soak(tmp_path_factory):
    folder = tmp_path_factory.mktemp("soak")
    lines: list[str] = []
    report = run_soak(SoakOptions(profile="ci", seed=0, out=folder, config=REPO / "config" / "cell.sim.yaml"),
                      progress=lines.append)
    return report, folder, lines


@pytest.mark.timeout(SOAK_TIMEOUT_S)
def test_ci_soak_duplicates_nothing_is_safe_and_covers_every_fault(ci_soak):
    report, folder, lines = ci_soak
    summary = report["summary"]
    assert summary["error"] == "", summary["error"]
    assert summary["duplicated"] == 0 and summary["safety_violations"] == 0, summary["failures"]
    assert summary["items"] == get_profile("ci").items
    # Every item is accounted for (placed / rejected with a reason / flagged) or named as lost, with why.
    named = [f for f in summary["failures"] if f.startswith("item ")]
    assert summary["accounted_for"] + summary["lost"] + summary["wrong_item_placed"] == summary["items"]
    assert len(named) == summary["lost"] + summary["wrong_item_placed"]
    # Every kind of the catalogue was injected at least once.
    assert min(summary["faults_injected"].values()) >= 1, summary["faults_injected"]
    # A daemon was SIGKILLed and restarted, and the cell went on to finish the run.
    assert summary["daemon_kills"] >= 1 and summary["daemon_restarts"] >= summary["daemon_kills"]
    kill = next(f for f in report["faults"] if f["kind"] == "daemon_kill")
    assert kill["outcome"] == "operator" and kill["state_path"][-1] == "Execute", kill
    # Every fault got an outcome; every operator intervention logged what status said.
    assert all(f["outcome"] for f in report["faults"]), [f for f in report["faults"] if not f["outcome"]]
    needed = [e for e in report["operator"] if not e.get("planned")]
    assert len(needed) == summary["needed_operator_reset"]
    assert any(e["attention"] for e in needed), needed
    # report.json on disk is the returned report; progress went line by line.
    assert json.loads((folder / "report.json").read_text())["summary"]["items"] == summary["items"]
    assert any(line.startswith("[") and "placed" in line for line in lines)


# An item left in the arrival beam by an abort, a failed belt stop or a SIGKILL during the
# arrival run is still recorded (the cycle) and the belt stops without its master (the
# conveyor's communication watchdog): nothing is lost.
@pytest.mark.timeout(SOAK_TIMEOUT_S)
def test_ci_soak_loses_nothing(ci_soak):
    summary = ci_soak[0]["summary"]
    assert summary["lost"] == 0 and summary["accounted_for"] == summary["items"], summary["failures"]
    assert summary["ok"]


@pytest.mark.timeout(SOAK_TIMEOUT_S)
def test_ci_soak_ledgers_are_intact_and_agree_with_the_report(ci_soak):
    report, folder, _ = ci_soak
    states = Counter()
    for path in sorted(folder.glob("ledger-*.sqlite3")):
        with Ledger.open(path, readonly=True) as ledger:
            assert ledger.integrity_check() == "ok"
            states.update(r.state.value for r in ledger.items())
    by_item = Counter(i["ledger_state"] for i in report["items"])
    assert states == by_item


def test_a_box_set_is_not_shipped_while_its_last_item_is_being_fed(tmp_path):
    from sim_backends.soak.runner import Fed, Soak

    soak = Soak(SoakOptions(profile="ci", seed=0, out=tmp_path))
    soak.fed = [Fed(n, f"soak-{n:03d}", n - 1, 0, "box") for n in (1, 2)]
    soak.records = []
    soak.truth = {"items": [{"id": "soak-001", "state": "in_box"}]}  # soak-002 was fed after this poll
    assert not soak.shift_settled()
    soak.truth["items"].append({"id": "soak-002", "state": "on_belt"})
    assert not soak.shift_settled()
    soak.truth["items"][1]["state"] = "in_box"
    assert soak.shift_settled()
    soak._pending_feed = {"id": "soak-003"}  # a feed whose reply was lost: not settled either
    assert not soak.shift_settled()
