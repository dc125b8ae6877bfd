"""The plant link's figures -> the part of docs/plant.md between its two marker lines.

    .venv/bin/python bench/plant_mqtt.py [--events 4000] [--records 300] [--no-doc]

1. Backlog drain: ``--events`` item events wait in the outbox (a broker that
   was away); a :class:`~cellctl.plant.mqtt.Publisher` sends them to a local
   Debian mosquitto (the tests' fixture: 127.0.0.1, persistence on) and
   ``mosquitto_sub`` (QoS 1) counts them: events per second from the first
   publish until the outbox is empty and the subscriber has every id.
2. The outbox's cost in the cell: ``--records`` ledger writes (an arrival and
   a reject, each its own ``synchronous=FULL`` transaction) with the outbox
   disabled and enabled: median milliseconds per write.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.provenance import source_commit  # noqa: E402
from cellctl.ledger import Ledger  # noqa: E402
from cellctl.ledger.outbox import Outbox  # noqa: E402
from cellctl.plant.mqtt import Publisher  # noqa: E402
from cellctl.plant.settings import MqttSettings  # noqa: E402
from tests.cellctl.plant.conftest import Mosquitto, Subscriber  # noqa: E402

DOC = ROOT / "docs" / "plant.md"
BEGIN, END = "<!-- bench/plant_mqtt.py: begin -->", "<!-- bench/plant_mqtt.py: end -->"


def drain(folder: Path, events: int) -> dict:
    broker = Mosquitto(folder / "broker")
    broker.start()
    try:
        with Ledger.open(folder / "drain.sqlite3") as book:
            outbox = Outbox(book)
            outbox.enable(limit=events + 10)
            for n in range(events // 2):
                book.add_item(f"item-{n:06d}")
                book.reject(f"item-{n:06d}", "bench")
            peer = Subscriber(broker, "cellctl/+/+/events", folder / "sub.txt", client_id="bench-peer")
            time.sleep(0.5)
            start = time.monotonic()
            with Publisher(MqttSettings(url=broker.url, site="bench", cell="c1"), outbox):
                while outbox.fill().waiting and time.monotonic() - start < 300:
                    time.sleep(0.01)
                emptied = time.monotonic() - start
                got = peer.wait_for(lambda e: len({x["id"] for x in e}) >= events, timeout_s=120)
                received = time.monotonic() - start
            peer.close()
        return {"events": events, "unique": len({e["id"] for e in got}), "emptied_s": emptied,
                "received_s": received, "rate": events / received}
    finally:
        broker.stop()


def record_cost(folder: Path, records: int) -> dict:
    """Alternate the writes of the two ledgers so that both meet the same disk."""
    times: dict[str, list[float]] = {"without": [], "with": []}
    with Ledger.open(folder / "cost-without.sqlite3") as plain, Ledger.open(folder / "cost-with.sqlite3") as sending:
        Outbox(sending).enable(limit=10 * records)
        for n in range(records):
            for key, book in (("without", plain), ("with", sending)):
                t0 = time.perf_counter()
                book.add_item(f"i{n}")
                times[key].append(time.perf_counter() - t0)
    return {key: 1000 * statistics.median(values) for key, values in times.items()}


def write_block(doc: Path, begin: str, end: str, text: str) -> None:
    """Replace the part of ``doc`` from the line ``begin`` to the line ``end`` (``text`` includes both)."""
    head, rest = doc.read_text().split(begin, 1)
    _old, tail = rest.split(end, 1)
    doc.write_text(head + text + tail)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--events", type=int, default=4000)
    parser.add_argument("--records", type=int, default=300)
    parser.add_argument("--no-doc", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        (folder / "broker").mkdir()
        d = drain(folder, args.events)
        c = record_cost(folder, args.records)
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    text = "\n".join([
        BEGIN,
        f"Measured {stamp} on {platform.machine()} (Python {platform.python_version()}), commit {source_commit()}, "
        f"with `.venv/bin/python bench/plant_mqtt.py --events {args.events} --records {args.records}`:",
        "",
        "| figure | value |",
        "|---|---|",
        f"| backlog of {d['events']} events drained to mosquitto, all at `mosquitto_sub` | {d['received_s']:.2f} s "
        f"({d['rate']:.0f} events/s; outbox empty after {d['emptied_s']:.2f} s; {d['unique']} unique ids) |",
        f"| one ledger write (an arrival), outbox disabled / enabled, median | {c['without']:.2f} ms / {c['with']:.2f} ms |",
        END,
    ])
    print(text)
    if not args.no_doc:
        write_block(DOC, BEGIN, END, text)
    return 0 if d["unique"] == d["events"] else 1


if __name__ == "__main__":
    sys.exit(main())
