"""The cell's MQTT link: the outbox drained to the broker, the retained state kept.

Topics (``ROOT`` = ``cellctl/<site>/<cell>``, docs/plant.md):

==================  ========  ======  =================================================
topic               QoS       retain  payload
==================  ========  ======  =================================================
``ROOT/events``     1         no      one event of :mod:`cellctl.ledger.outbox` (JSON)
``ROOT/status``     1         yes     ``online``; ``offline`` as the last will and at close
``ROOT/state``      1         yes     PackML state and unit mode (JSON)
``ROOT/counters``   1         yes     processed / defective / placed / speed (JSON)
``ROOT/attention``  1         yes     what an operator must do, the outbox when filling
==================  ========  ======  =================================================

Nothing is lost
---------------
:class:`Publisher` runs one thread of its own besides paho's network loop.
It reads the outbox in ``seq`` order and hands at most ``window`` events to
paho at a time, all on the one ``events`` topic (MQTT keeps the order of one
client's messages on a topic); it deletes an event from the outbox only when
paho reports the broker's PUBACK.  While the broker is away paho keeps the
unacknowledged ones and sends them again, in order, after it reconnected
(backoff 1 s doubling to ``reconnect_max_s``); a process that dies loses
paho's memory but not the outbox, which the next publisher sends from its
oldest row.  A consumer may thus see an event twice and drops it by ``id``.

Never blocks the cell
---------------------
The cell never waits on the broker: its ledger writes put rows in the outbox
and return.  This thread reads and deletes outbox rows under the ledger's
lock, one short transaction per batch of acknowledgements.  A refused login,
an unreachable broker or a ledger error becomes :attr:`Publisher.status`
(and one log line per change), never an exception into the cell.
"""

from __future__ import annotations

import collections
import json
import threading
import time
from collections.abc import Callable
from datetime import datetime, timezone
from typing import Any

from cellctl.errors import KNOWN_ERRORS, ConfigError
from cellctl.ledger.outbox import Outbox, fill_message
from cellctl.logs import get_logger
from cellctl.plant.settings import BrokerLink, MqttSettings

log = get_logger("plant.mqtt")

ONLINE, OFFLINE = "online", "offline"
STATE_KEYS = ("schema", "state", "state_current", "unit_mode", "unit_mode_current", "stop_reason")
COUNTER_KEYS = ("schema", "processed", "defective", "placed", "needs_attention", "items_total", "box_set",
                "mach_speed", "cur_mach_speed")


def topics(root: str) -> dict[str, str]:
    """The topic of each kind of message under ``root``.

    >>> topics("cellctl/hall-2/cell-4")["events"]
    'cellctl/hall-2/cell-4/events'
    """
    return {name: f"{root}/{name}" for name in ("events", "status", "state", "counters", "attention")}


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _paho():
    try:
        import paho.mqtt.client as mqtt
    except ImportError as err:  # the plant extra
        raise ConfigError("mqtt: needs paho-mqtt (pip install 'cellctl[plant]')") from err
    return mqtt


def make_client(link: BrokerLink, client_id: str, *, reconnect_max_s: float = 30.0) -> Any:
    """A paho client (MQTT 3.1.1, clean session) with the link's credentials and TLS."""
    mqtt = _paho()
    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id, protocol=mqtt.MQTTv311,
                         clean_session=True)
    client.reconnect_delay_set(min_delay=1, max_delay=max(1, int(reconnect_max_s)))
    if link.username is not None:
        client.username_pw_set(link.username, link.read_password())
    if link.tls_enabled:
        tls = link.tls
        try:
            client.tls_set(ca_certs=str(tls.ca_file) if tls and tls.ca_file else None,
                           certfile=str(tls.cert_file) if tls and tls.cert_file else None,
                           keyfile=str(tls.key_file) if tls and tls.key_file else None)
        except (OSError, ValueError) as err:
            raise ConfigError(f"mqtt.tls: {err}") from err
    return client


class Publisher:
    """Drain ``outbox`` to the broker of ``settings``; keep the retained state of ``tags()``.

    ``tags`` returns :func:`cellctl.plant.tags.cell_tags` (None: no retained state).
    Start with :meth:`start`; :meth:`close` joins both threads.
    """

    def __init__(self, settings: MqttSettings, outbox: Outbox, *, tags: Callable[[], dict[str, Any]] | None = None,
                 window: int = 100, poll_s: float = 0.05, reconnect_max_s: float = 30.0) -> None:
        self.settings = settings
        self.outbox = outbox
        self._tags = tags
        self.window = window
        self.poll_s = poll_s
        self.reconnect_max_s = reconnect_max_s
        self.topics = topics(settings.topic_root)
        self._mqtt = _paho()
        self._client: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._connected = threading.Event()
        # mid -> seq of the events handed to paho and not yet acknowledged (drain thread only).
        self._inflight: dict[int, int] = {}
        self._cursor = 0
        # Filled by paho's thread, emptied by the drain thread (deque: no lock shared with paho's).
        self._acked: collections.deque[int] = collections.deque()
        self._connects = 0
        self._last_tags: dict[str, Any] = {}
        self._next_tags = 0.0
        self.published = 0
        self.acknowledged = 0
        self._problem = ""
        self._last_error: dict[str, str] | None = None  # the latest problem and when, kept once over
        self._problem_lock = threading.Lock()

    # -- lifecycle -----------------------------------------------------------

    def start(self) -> "Publisher":
        s = self.settings
        client = make_client(s, f"cellctl-{s.site}-{s.cell}", reconnect_max_s=self.reconnect_max_s)
        client.max_inflight_messages_set(min(self.window, 65000))
        client.will_set(self.topics["status"], OFFLINE, qos=1, retain=True)
        client.on_connect = self._on_connect
        client.on_connect_fail = self._on_connect_fail
        client.on_disconnect = self._on_disconnect
        client.on_publish = self._on_publish
        self._client = client
        with self._problem_lock:
            self._problem = f"connecting to {s.url}"
        client.connect_async(s.host, s.port, keepalive=s.keepalive_s)
        client.loop_start()
        self._thread = threading.Thread(target=self._run, name="cellctl-mqtt", daemon=True)
        self._thread.start()
        return self

    def close(self, *, drain_s: float = 2.0) -> None:
        """Wait up to ``drain_s`` for the events in flight, say ``offline``, disconnect, join."""
        if self._thread is not None:
            deadline = time.monotonic() + drain_s
            while self._inflight and self._connected.is_set() and time.monotonic() < deadline:
                time.sleep(0.02)
            self._stop.set()
            self._thread.join(timeout=5)
            self._thread = None
        self._flush_acks()
        if self._client is not None:
            if self._connected.is_set():
                info = self._client.publish(self.topics["status"], OFFLINE, qos=1, retain=True)
                try:
                    info.wait_for_publish(timeout=1.0)
                except (RuntimeError, ValueError):
                    pass
            self._client.disconnect()
            self._client.loop_stop()
            self._client = None

    def __enter__(self) -> "Publisher":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- what an operator sees -----------------------------------------------

    @property
    def status(self) -> dict[str, Any]:
        """``connected``, ``broker``, ``message`` (the problem now, if any), ``last_error``
        (``{"message", "time"}`` of the latest problem, kept after it is over; None: none yet),
        the outbox fill and counts."""
        try:
            fill = self.outbox.fill()
            waiting, limit, outbox_message = fill.waiting, fill.limit, fill_message(fill)
        except KNOWN_ERRORS as err:
            waiting, limit, outbox_message = None, None, f"outbox unreadable: {err}"
        with self._problem_lock:
            problem, last_error = self._problem, self._last_error
        return {"connected": self._connected.is_set(), "broker": self.settings.url,
                "topic_root": self.settings.topic_root, "message": outbox_message or problem, "last_error": last_error,
                "outbox_waiting": waiting, "outbox_limit": limit, "in_flight": len(self._inflight),
                "published": self.published, "acknowledged": self.acknowledged}

    def _set_problem(self, text: str) -> None:
        with self._problem_lock:
            changed, self._problem = text != self._problem, text
            if text:
                self._last_error = {"message": text, "time": _now()}
        if changed and text:
            log.warning("mqtt", message=text)
        elif changed:
            log.info("mqtt connected", broker=self.settings.url)

    # -- paho's thread ---------------------------------------------------------

    def _on_connect(self, client: Any, _userdata: Any, _flags: Any, reason_code: Any, _properties: Any) -> None:
        if reason_code.is_failure:
            self._set_problem(f"broker {self.settings.url} refused the connection: {reason_code} "
                              "(check mqtt.username and the password); retrying")
            return
        self._connects += 1
        client.publish(self.topics["status"], ONLINE, qos=1, retain=True)
        self._last_tags = {}  # publish the retained state again
        self._next_tags = 0.0
        self._connected.set()
        self._set_problem("")

    def _on_connect_fail(self, _client: Any, _userdata: Any) -> None:
        tls = " or its TLS certificate not trusted (mqtt.tls.ca_file)" if self.settings.tls_enabled else ""
        self._set_problem(f"broker {self.settings.url} unreachable{tls}; retrying (backoff up to "
                          f"{self.reconnect_max_s:g} s); events wait in the outbox")

    def _on_disconnect(self, _client: Any, _userdata: Any, _flags: Any, reason_code: Any, _properties: Any) -> None:
        was = self._connected.is_set()
        self._connected.clear()
        if was and not self._stop.is_set():
            self._set_problem(f"lost the broker {self.settings.url} ({reason_code}); reconnecting; "
                              "events wait in the outbox")

    def _on_publish(self, _client: Any, _userdata: Any, mid: int, _reason_code: Any, _properties: Any) -> None:
        self._acked.append(mid)

    # -- the drain thread ------------------------------------------------------

    def _run(self) -> None:
        failing = ""
        while not self._stop.wait(self.poll_s):
            try:
                self._flush_acks()
                if self._connected.is_set():
                    self._send_pending()
                    self._send_tags()
            except KNOWN_ERRORS as err:  # a ledger that cannot be read now: say so, try again
                failing = f"outbox: {err}"
                self._set_problem(failing)
                continue
            except Exception as err:  # noqa: BLE001 -- the cell must never lose its link thread
                failing = f"mqtt publisher: {type(err).__name__}: {err}"
                self._set_problem(failing)
                continue
            if failing:  # the round passed again: the problem is over
                with self._problem_lock:
                    if self._problem == failing:
                        self._problem = ""
                failing = ""

    def _flush_acks(self) -> None:
        seqs = []
        while self._acked:
            seq = self._inflight.pop(self._acked.popleft(), None)
            if seq is not None:
                seqs.append(seq)
        if seqs:
            self.outbox.acknowledge(seqs)
            self.acknowledged += len(seqs)

    def _send_pending(self) -> None:
        room = self.window - len(self._inflight)
        if room <= 0:
            return
        extra = {"site": self.settings.site, "cell": self.settings.cell}
        for event in self.outbox.pending(after=self._cursor, limit=room):
            payload = json.dumps({**event.message(), **extra}, separators=(",", ":"), ensure_ascii=False)
            info = self._client.publish(self.topics["events"], payload, qos=1)
            if info.rc not in (self._mqtt.MQTT_ERR_SUCCESS, self._mqtt.MQTT_ERR_NO_CONN):
                self._set_problem(f"could not hand event {event.seq} to the MQTT client: "
                                  f"{self._mqtt.error_string(info.rc)}")
                return
            self._inflight[info.mid] = event.seq
            self._cursor = event.seq
            self.published += 1

    def _send_tags(self) -> None:
        if self._tags is None or time.monotonic() < self._next_tags:
            return
        self._next_tags = time.monotonic() + self.settings.status_period_s
        tags = self._tags()
        attention = {"schema": tags.get("schema"), "count": tags.get("attention_count", 0),
                     "needs_attention": tags.get("needs_attention", 0), "items": tags.get("attention", [])}
        link = self.status["message"]
        if link and link.startswith("outbox"):
            attention["items"] = [*attention["items"], {"what": link, "do": "bring the broker back"}]
            attention["count"] += 1
        for name, payload in (("state", {k: tags.get(k) for k in STATE_KEYS}),
                              ("counters", {k: tags.get(k) for k in COUNTER_KEYS}),
                              ("attention", attention)):
            if self._last_tags.get(name) != payload:
                self._client.publish(self.topics[name], json.dumps({**payload, "time": _now()}), qos=1, retain=True)
                self._last_tags[name] = payload
