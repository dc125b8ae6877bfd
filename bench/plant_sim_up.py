"""Must-show 1 of the plant link, measured -> the part of docs/plant.md between its marker lines.

    .venv/bin/python bench/plant_sim_up.py [--away 60] [--speed 2] [--no-doc]

The scenario of tests/sim_backends/test_up_plant.py (``broker_away_run``): 12
items through ``cellctl sim up --mqtt URL --restart`` against a Debian mosquitto
started here on 127.0.0.1; the broker stopped once ``mosquitto_sub`` (a
persistent QoS 1 session) has two ``placed`` events and kept away for at least
``--away`` seconds, the daemon SIGKILLed between two items while events wait in
the outbox, restarted by ``sim up``, reset and started again.  Reports what the
peer received (events, duplicates, ``placed`` per item after dedup by id,
order) and how long each phase took, in real seconds on this machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.plant_mqtt import DOC, write_block  # noqa: E402
from bench.provenance import source_commit  # noqa: E402
from tests.cellctl.plant.conftest import Mosquitto  # noqa: E402
from tests.sim_backends.test_up_plant import ITEMS, broker_away_run  # noqa: E402

BEGIN, END = "<!-- bench/plant_sim_up.py: begin -->", "<!-- bench/plant_sim_up.py: end -->"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--away", type=float, default=60.0, help="Seconds the broker stays away at least.")
    parser.add_argument("--speed", type=float, default=2.0, help="sim up --speed K.")
    parser.add_argument("--no-doc", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        (folder / "broker").mkdir()
        broker = Mosquitto(folder / "broker")
        broker.start()
        try:
            run = broker_away_run(folder, broker, away_s=args.away, speed=args.speed)
        finally:
            broker.stop()
    events = run["events"]
    unique = list({e["id"]: e for e in events}.values())
    placed = [e for e in unique if e["event"] == "placed"]
    per_item = {item: sum(e["item"] == item for e in placed) for item, _state in run["records"]}
    in_order = [e["item"] for e in placed] == [item for item, _state in run["records"]]
    ok = (set(per_item.values()) == {1} and len(per_item) == ITEMS and in_order
          and set(run["waiting_at_kill"]) <= {e["id"] for e in unique} and run["exit_code"] == 0)
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    load = " / ".join(f"{x:.1f}" for x in os.getloadavg())
    text = "\n".join([
        BEGIN,
        f"Measured {stamp} on {platform.machine()} (Python {platform.python_version()}, load {load} at the end, "
        f"2 cores shared), commit {source_commit()}, with `.venv/bin/python bench/plant_sim_up.py --away {args.away:g} "
        f"--speed {args.speed:g}`:",
        "",
        "| figure | value |",
        "|---|---|",
        f"| items placed (ledger) / `placed` events at `mosquitto_sub` after dedup by id | "
        f"{sum(s == 'placed' for _i, s in run['records'])} / {len(placed)} (one per item: "
        f"{'yes' if set(per_item.values()) == {1} else 'NO'}; in the ledger's order: {'yes' if in_order else 'NO'}) |",
        f"| events at the peer: received / unique / duplicates dropped | {len(events)} / {len(unique)} / "
        f"{len(events) - len(unique)} |",
        f"| broker away | {run['away_s']:.1f} s; {run['waiting_at_return']} events waited in the outbox at its return |",
        f"| SIGKILL of the daemon | {len(run['waiting_at_kill'])} events waiting in the outbox, all at the peer later; "
        f"`sim up --restart` had the new daemon answering after {run['restart_s']:.1f} s |",
        f"| the broker back to the last batch placed and every event at the peer | {run['after_return_s']:.1f} s |",
        f"| items recorded / not placed (rejected or flagged, replaced by another) / operator recoveries "
        f"(clear, reset, start after an abort of the loaded machine) | {len(run['records'])} / "
        f"{sum(s != 'placed' for _i, s in run['records'])} / {len(run['recoveries'])} |",
        f"| whole run (sim up start to its exit {run['exit_code']}) | {run['wall_s']:.0f} s |",
        END,
    ])
    print(text)
    if not args.no_doc:
        write_block(DOC, BEGIN, END, text)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
