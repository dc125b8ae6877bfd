"""The soak's operator: polls ``status`` and, when the machine rests outside Execute
with no injected fault still explaining it, reads the ``attention`` list, logs it and acts
(reset button after an abort, the item taken off the pads or the belt when the ledger
flags it, outputs forced off in Manual mode, Production, Reset, Start).

A mixin of :class:`sim_backends.soak.runner.Soak` (it reads the soak's state)."""

from __future__ import annotations

import time
from typing import Any

from cellctl.errors import CellError, SupervisorError
from sim_backends.harness.feeder import ENTRY_Y_MM

MODEL_EYE_Y_MM = -900.0  # the model station's photo-eye (sim_backends.plant.belt)
EYE_WINDOW_MM = 140.0  # an item's centre this close to the beam blocks it (the largest cloths: 130 mm half extent)
REST_STATES = ("Stopped", "Aborted", "Held", "Suspended", "Idle", "Complete")


class Operator:
    """The operator's interventions (see the module docstring)."""

    def operator_step(self) -> None:
        """No injected fault explains a machine resting outside Execute: act."""
        if self.active is not None or self.daemon is None:
            return
        if self.finals() >= self.profile.items and len(self.fed) >= self.profile.items:
            return
        state = self.state()
        if state == "down":
            self.restart_daemon()
            self.intervene("the daemon was not running")
            return
        if state in REST_STATES:
            since = getattr(self, "_rest_since", None) or time.monotonic()
            self._rest_since = since
            if time.monotonic() - since >= self.options.operator_patience_s + 3.0:
                self._rest_since = None
                self.intervene(f"machine {state} with no fault injected")
        else:
            self._rest_since = None

    def safe_command(self, command_name: str, wait_s: float = 0.0, **fields: Any) -> dict[str, Any] | None:
        try:
            return self.daemon.command(command_name, wait_s, **fields)
        except CellError as err:
            return {"ok": False, "error": str(err)}

    def operator_unhold(self) -> None:
        for _ in range(20):
            reply = self.safe_command("unhold", 10.0)
            if reply and reply.get("outcome") == "done":
                return
            self.poll_status()
            if self.state() != "Held":
                return
            time.sleep(0.5)

    def intervene(self, why: str) -> None:
        """The operator reads ``status``, logs what it said, and brings the cell back to Execute."""
        self.interventions += 1
        self.poll_status()
        entry = {"plant_s": round(self.plant_s() - self.t0_plant, 2), "why": why, "state": self.state(),
                 "attention": list((self.status or {}).get("attention") or []), "actions": []}
        late = self.last_settled
        if self.active is not None:
            self.active.record["outcome"] = "operator"
            self.active.record["operator"].append(len(self.operator_log))
            entry["fault"] = self.active.planned.index + 1
        elif late is not None and self.plant_s() - late[1] <= self.options.late_plant_s \
                and late[0]["outcome"] in ("absorbed", "recovered"):
            # The consequence came after the fault was counted absorbed: it was not.
            late[0]["outcome"] = "operator"
            late[0]["late"] = True
            late[0]["operator"].append(len(self.operator_log))
            entry["fault"] = late[0]["index"] + 1
            entry["why"] += f" (late consequence of fault {late[0]['index'] + 1} ({late[0]['kind']}))"
        else:
            # Not explained by an injected fault (e.g. a following error of a starved servo stream).
            self.spontaneous += 1
            entry["fault"] = None
        self.operator_log.append(entry)
        said = "; ".join(f"{a.get('what')} → {a.get('do')}" for a in entry["attention"]) or "(attention list empty)"
        self.say(f"{self.tag()} operator ({entry['why']}): status {entry['state']}: {said}")
        try:
            self.operator_start(why, entry=entry)
        except CellError as err:
            entry["actions"].append(f"failed: {err}")
            self.say(f"{self.tag()} operator could not restart the cell: {err}")
        if self.active is not None:
            self.poll_status()
            self.active.record["state_path"].append(self.state())
            self.finish_fault()

    def operator_start(self, why: str, entry: dict[str, Any] | None = None, planned: bool = False) -> None:
        """From any rest state to Execute: the reset button after an abort, items
        the ledger flags taken away, valves off, Production, Reset, Start."""
        actions = entry["actions"] if entry is not None else []
        if planned:
            self.operator_log.append({"plant_s": round(self.plant_s() - self.t0_plant, 2), "why": why,
                                      "state": self.state(), "attention": [], "actions": actions, "planned": True})
        self.sim_call("DELETE", "/faults")  # nothing injected may linger into the restart
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            self.observe()
            self.poll_status()
            state = self.state()
            if state == "down":
                self.restart_daemon()
                actions.append("restarted the daemon")
                continue
            if state == "Execute":
                return
            if state not in REST_STATES:
                time.sleep(0.3)  # acting state: let it complete
                continue
            if state == "Aborted":
                # The interlock trip latches: a rising edge of the reset button issues Clear.
                self.sim_call("POST", "/safety", {"estop_healthy": True, "door_closed": True})
                self.sim_call("POST", "/safety", {"reset_button": True})
                time.sleep(0.3)
                self.sim_call("POST", "/safety", {"reset_button": False})
                actions.append("reset button")
                if self.wait_state(("Stopped",), 5.0) != "Stopped":
                    self.safe_command("clear", 10.0)
                    actions.append("clear")
                continue
            if state == "Held":
                self.safe_command("unhold", 10.0)
                actions.append("unhold")
                continue
            if state == "Suspended":
                reply = self.safe_command("unsuspend", 10.0)
                actions.append("unsuspend")
                if not reply or reply.get("ok") is False:
                    self.safe_command("stop", 10.0)
                    actions.append("stop")
                continue
            if state in ("Stopped", "Complete"):
                self.take_flagged_items(actions)
                self.safe_command("mode", 0.0, mode="production")
                reply = self.safe_command("reset", 20.0)
                actions.append("reset")
                if not reply or reply.get("outcome") != "done":
                    actions.append(f"reset: {(reply or {}).get('error') or (reply or {}).get('reason')}")
                    time.sleep(1.0)
                continue
            if state == "Idle":
                for _ in range(40):  # Start is refused while the air pressure is not yet stable
                    reply = self.safe_command("start", 20.0)
                    if reply and reply.get("outcome") == "done":
                        break
                    self.poll_status()
                    if self.state() != "Idle":
                        break
                    time.sleep(0.5)
                actions.append("start")
                continue
        raise SupervisorError(f"the cell did not return to Execute within 120 s ({why}); state {self.state()}")

    def wait_state(self, states: tuple[str, ...], timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.poll_status()
            if self.state() in states:
                break
            time.sleep(0.2)
        return self.state()

    def take_flagged_items(self, actions: list[str]) -> None:
        """Items in the pads, and items the ledger flags that still lie on the belt,
        are taken away by hand (``DELETE /items/<id>``); the valves are forced off."""
        self.observe()
        plant = {i["id"]: i for i in self.truth.get("items", [])}
        flagged = {self.match[r.item_id] for r in self.records
                   if r.state.value == "needs_attention" and r.item_id in self.match}
        held = [i["id"] for i in plant.values() if i["state"] == "held"]
        for plant_id in held + sorted(p for p in flagged if plant.get(p, {}).get("state") == "on_belt"):
            self.sim_call("DELETE", f"/items/{plant_id}")
            actions.append(f"took {plant_id} ({plant[plant_id]['state']}) away")
        # Workaround (counted, see the module docstring): an item the ledger has no
        # record of, left standing in the model station's photo-eye beam by an abort
        # during the arrival run, is never seen again (the arrival waits for a rising
        # edge); the operator puts it back at the entry so that it arrives again.
        matched = set(self.match.values())
        for fed in (self.shift_items() if self.options.refeed_unseen else ()):
            item = plant.get(fed.plant_id)
            if (item is not None and item["state"] == "on_belt" and fed.plant_id not in matched
                    and abs(item["y_mm"] - MODEL_EYE_Y_MM) <= EYE_WINDOW_MM):
                self.sim_call("POST", f"/items/{fed.plant_id}", {"y_mm": ENTRY_Y_MM})
                self.refed += 1
                actions.append(f"put {fed.plant_id} (unrecorded, in the model station's photo-eye beam) back at the entry")
        if held:
            self.safe_command("mode", 0.0, mode="maintenance")
            for pad in (1, 2, 3, 4):
                self.safe_command("force_output", 0.0, name=f"valve_{pad}", on=False)
            self.safe_command("mode", 0.0, mode="production")
            actions.append("valves off (Maintenance mode)")

    # -- box sets ----------------------------------------------------------------------
