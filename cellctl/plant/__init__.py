"""The cell in the plant: item events over MQTT, the PackML state over OPC UA.

* :mod:`~cellctl.plant.settings` -- the ``mqtt:`` and ``opcua:`` sections.
* :mod:`~cellctl.plant.tags` -- the cell's plant-facing values (PackML
  state, unit mode, counters, attention) from the Controller's ``status()``
  and the ledger, one place for both protocols.
* :mod:`~cellctl.plant.mqtt` -- :class:`~cellctl.plant.mqtt.Publisher`: drains
  the ledger's outbox (:mod:`cellctl.ledger.outbox`) to the broker with QoS 1
  and keeps the retained state topics (paho-mqtt).
* :mod:`~cellctl.plant.view` -- the plant view: every cell's retained topics
  (``cellctl plant status``).
* :mod:`~cellctl.plant.opcua` -- the PackML server (asyncua, OPC 30050).

The libraries are the ``plant`` extra; a module that needs one says so with
a :class:`~cellctl.errors.ConfigError` when it is missing.  The topic tree, the
payloads and the address space are docs/plant.md.

Errors: :class:`~cellctl.errors.ConfigError` for a section or a missing
library (at start-up); at run time a broker or a client that misbehaves is a
status message (:attr:`~cellctl.plant.mqtt.Publisher.status`), never an
exception into the cell.
"""
