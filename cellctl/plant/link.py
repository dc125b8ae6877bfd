"""What the daemon starts for the plant: :class:`PlantLink`, from the two sections.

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
from cellctl.plant.settings import MqttSettings, OpcUaSettings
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
