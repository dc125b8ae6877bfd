"""What the daemon starts for the plant: :class:`PlantLink`, from the two sections.

The daemon layer does not import this one (it is above the daemon: it uses
its access rules and audit log); ``cellctl daemon`` hands
:func:`start_plant_link` to the service, which calls it once the cell runs.

``PlantLink(sections.mqtt, sections.opcua, controller, ledger, audit=...)``
``.start()`` enables the ledger's outbox (or disables it: a cell without a
broker must not fill it), starts the MQTT :class:`~cellctl.plant.mqtt.Publisher`
and the OPC UA :class:`~cellctl.plant.opcua.PackMLServer`, both fed by one
:class:`~cellctl.plant.tags.TagSource` on the Controller's ``status()`` and
the ledger's item counts.  A section that cannot start (a missing nodeset, a
port in use, no ledger for the outbox) is a :class:`~cellctl.errors.ConfigError`
at start-up, with what already started closed again; at run time the link's
problems are :meth:`PlantLink.status`, never the cell's.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from cellctl.errors import ConfigError
from cellctl.ledger.outbox import Outbox
from cellctl.logs import get_logger
from cellctl.plant.settings import MqttSettings, OpcUaSettings, plant_sections
from cellctl.plant.tags import TagSource

log = get_logger("plant")


class PlantLink:
    def __init__(self, mqtt: MqttSettings | None, opcua: OpcUaSettings | None, controller: Any, ledger: Any, *,
                 audit: Callable[[dict[str, Any]], None] = lambda entry: None) -> None:
        self.mqtt, self.opcua = mqtt, opcua
        self.controller = controller
        self.ledger = ledger
        self.audit = audit
        self.publisher: Any = None
        self.server: Any = None

    def start(self) -> "PlantLink":
        outbox = Outbox(self.ledger) if self.ledger is not None else None
        if self.mqtt is not None and outbox is None:
            raise ConfigError("mqtt: the events wait in the ledger's outbox; run the daemon with a ledger")
        if outbox is not None:
            if self.mqtt is not None:
                outbox.enable(limit=self.mqtt.outbox_limit)
            else:
                outbox.disable()
        counts = self.ledger.item_counts if self.ledger is not None else dict
        source = TagSource(self.controller.status, counts)
        try:
            if self.mqtt is not None:
                from cellctl.plant.mqtt import Publisher

                self.publisher = Publisher(self.mqtt, outbox, tags=source.read).start()
                log.info("plant mqtt", broker=self.mqtt.url, topics=self.mqtt.topic_root)
            if self.opcua is not None:
                from cellctl.plant.opcua import PackMLServer

                self.server = PackMLServer(self.opcua, self.controller, source.read, audit=self.audit).start()
        except BaseException:
            self.close()
            raise
        return self

    def status(self) -> dict[str, Any]:
        """``{"mqtt": the publisher's status or None, "opcua": {"endpoint", "problem"} or None}``."""
        return {"mqtt": self.publisher.status if self.publisher is not None else None,
                "opcua": ({"endpoint": self.opcua.endpoint, "problem": self.server.problem}
                          if self.server is not None else None)}

    def close(self) -> None:
        if self.server is not None:
            self.server.close()
            self.server = None
        if self.publisher is not None:
            self.publisher.close()
            self.publisher = None

    def __enter__(self) -> "PlantLink":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def start_plant_link(config: Any, controller: Any, ledger: Any, audit_log: Any, *, source: str) -> PlantLink | None:
    """The daemon's hook: validate the ``mqtt:``/``opcua:`` sections of ``config``
    (a :class:`~cellctl.config.cell.CellConfig`, read from ``source``) and start
    the link; None when the configuration has neither.  OPC UA calls go to
    ``audit_log`` (the daemon's :class:`~cellctl.daemon.audit.AuditLog`) as
    ``opcua:USER``, ``requested`` before they reach the cell."""
    sections = plant_sections({"mqtt": config.mqtt, "opcua": config.opcua}, source=source)
    if sections.mqtt is None and sections.opcua is None:
        if ledger is not None:
            Outbox(ledger).disable()
        return None

    def audit(entry: dict[str, Any]) -> None:
        audit_log.record(command={"cmd": entry["command"], "via": entry["via"]}, outcome=entry["outcome"],
                         uid=-1, user=f"opcua:{entry['user']}", pid=0, reason=entry["reason"] or None)

    return PlantLink(sections.mqtt, sections.opcua, controller, ledger, audit=audit).start()
