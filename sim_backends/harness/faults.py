"""The soak's fault injector: the seeded plan fired one fault at a time at its moment
(plant faults over the simulator's ``POST /faults``; operator Hold/Unhold and Stop over the
control socket; SIGKILL of the daemon and its restart), and what the machine did next.

A mixin of :class:`sim_backends.soak.runner.Soak` (it reads the soak's state: the daemon,
the simulator, the ledger records and the plan)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from sim_backends.harness.operator import REST_STATES
from sim_backends.harness.report import current_item

if TYPE_CHECKING:  # the soak's plan (sim_backends.soak imports this module)
    from sim_backends.soak.schedule import PlannedFault


@dataclass
class ActiveFault:
    planned: PlannedFault
    record: dict[str, Any]
    fired_real: float
    end_plant_s: float
    resumed: bool = False  # hold/stop: the operator's planned resume done
    rest_since: float | None = None
    execute_since: float | None = None
    execute_since_plant: float | None = None


class FaultInjector:
    """Fires the soak's planned faults and records each one's outcome (see the module docstring)."""

    def faults_step(self) -> None:
        if self.active is not None:
            self.observe_fault()
            return
        pending = self.plan[self.next_fault] if self.next_fault < len(self.plan) else None
        if (pending is not None and pending.kind == "vacuum_leak" and self.state() == "Execute"
                and self.progress_value() >= pending.at_progress and current_item(self.records)[1] == "place"):
            self.next_fault += 1  # the carry it waited for: at once, even while the feeder waits
            item_id, step = current_item(self.records)
            self.fire(pending, item_id, step)
            return
        if self.next_fault >= len(self.plan) or self.state() != "Execute":
            return
        planned = self.plan[self.next_fault]
        progress = self.progress_value()
        all_through = len(self.fed) >= self.profile.items and self.shift_settled()
        if progress < planned.at_progress and not all_through:
            return
        item_id, step = current_item(self.records)
        if planned.kind == "vacuum_leak" and step != "place" and not all_through:
            # "A vacuum leak while carrying": it waits for the next carry; a later
            # fault that is due already goes first.
            later = next((j for j in range(self.next_fault + 1, len(self.plan))
                          if self.plan[j].kind != "vacuum_leak" and self.plan[j].at_progress <= progress), None)
            if later is None or progress < planned.at_progress + 2.0:
                return  # the others wait up to two items for the carry
            self.plan[self.next_fault], self.plan[later] = self.plan[later], self.plan[self.next_fault]
            planned = self.plan[self.next_fault]
        self.next_fault += 1
        self.fire(planned, item_id, step)

    def fire(self, planned: PlannedFault, item_id: str | None, step: str) -> None:
        record = {**planned.as_dict(), "fired_plant_s": round(self.plant_s() - self.t0_plant, 2),
                  "fired_real_s": round(time.monotonic() - self.started_real, 1), "item": item_id, "step": step,
                  "plant_item": self.plant_id_of(item_id) or self.arriving_item(), "state_before": self.state(),
                  "state_path": [self.state()], "outcome": None, "operator": []}
        kind = planned.kind
        from sim_backends.soak.profiles import PLANT_KINDS

        if kind in PLANT_KINDS:
            self.sim_call("POST", "/faults", {"kind": kind, "duration_s": planned.duration_s, **planned.params})
        elif kind == "hold":
            self.safe_command("hold")
        elif kind == "stop":
            self.safe_command("stop")
        elif kind == "daemon_kill":
            self.daemon.kill()
            record["state_path"].append("killed")
        self.faults.append(record)
        self.active = ActiveFault(planned, record, time.monotonic(), self.plant_s() + planned.duration_s)
        params = ", ".join(f"{k}={v}" for k, v in planned.params.items())
        self.say(f"{self.tag()} fault {planned.index + 1} {kind} ({params + ', ' if params else ''}"
                 f"{planned.duration_s:g} s) at step {step} of {record['plant_item'] or '-'} | state {self.state()}")
        if kind == "daemon_kill":
            self.restart_daemon()

    def restart_daemon(self) -> None:
        """As systemd's Restart=always would: at once, same ledger."""
        self.start_daemon()
        self.daemon_restarts += 1
        if self.active is not None:
            self.active.record["state_path"].append(self.state())

    def arriving_item(self) -> str | None:
        """The fed item on the belt that has no ledger record yet (the one arriving)."""
        matched = set(self.match.values())
        plant = {i["id"]: i["state"] for i in self.truth.get("items", [])}
        return next((f.plant_id for f in self.shift_items()
                     if f.plant_id not in matched and plant.get(f.plant_id) == "on_belt"), None)

    def plant_id_of(self, item_id: str | None) -> str | None:
        return self.match.get(item_id) if item_id is not None else None

    def observe_fault(self) -> None:
        active = self.active
        record = active.record
        state = self.state()
        if record["state_path"][-1] != state:
            record["state_path"].append(state)
        now = time.monotonic()
        if self.plant_s() < active.end_plant_s:
            return  # still active
        kind = active.planned.kind
        if kind in ("hold", "stop") and not active.resumed:
            active.resumed = True
            if kind == "hold":
                self.operator_unhold()
            else:
                self.operator_start(f"planned restart after the operator's Stop (fault {active.planned.index + 1})",
                                    planned=True)
            return
        if state == "Execute":
            active.execute_since = active.execute_since or now
            active.execute_since_plant = active.execute_since_plant or self.plant_s()
            # Execute for a while (plant time) before "absorbed": a latched drive fault
            # shows only at the next move, a lost frame at the next grab.
            if (now - active.execute_since >= 1.0
                    and self.plant_s() - active.execute_since_plant >= self.options.settle_plant_s):
                left = any(s not in ("Execute",) for s in record["state_path"])
                if record["outcome"] is None:
                    record["outcome"] = ("planned" if kind in ("hold", "stop") else
                                         "recovered" if left else "absorbed")
                self.finish_fault()
            return
        active.execute_since = active.execute_since_plant = None
        if state in REST_STATES:
            active.rest_since = active.rest_since or now
        patience = self.options.operator_patience_s + (3.0 if state == "Suspended" else 0.0)
        if active.rest_since is not None and now - active.rest_since >= patience:
            self.intervene(f"after fault {active.planned.index + 1} ({kind})")

    def finish_fault(self) -> None:
        record = self.active.record
        self.last_settled = (record, self.plant_s())
        self.say(f"{self.tag()} fault {record['index'] + 1} {record['kind']} → {record['outcome']} "
                 f"({' → '.join(record['state_path'])})")
        self.active = None

    # -- the operator -----------------------------------------------------------------
