"""The maintenance page: homing, the hold-to-run jog pendant, live joints and tool pose, I/O forcing.

==========================  =======  =====================================================
path                        method   what
==========================  =======  =====================================================
``/maint``                  GET      the page (its controls are drawn for a maint login only)
``/maint/events``           GET      server-sent events: ``maint`` with the joints, the tool
                                     pose, homing, the motion and the I/O (a login needed)
``/api/maint/home``         POST     ``{"joint": "S1"}``, ``{"joint": null}`` (all) → ``home``
``/api/maint/jog``          POST     one keep-alive of a held jog button (below)
``/api/maint/jog_stop``     POST     ``{"hold": ID}``: the button was let go → ``jog_stop``
``/api/maint/force``        POST     ``{"name": "vacuum_1", "on": true}`` → ``force_output``
``/api/maint/mode``         POST     ``{"mode": "maintenance"}`` → ``mode``
==========================  =======  =====================================================

Every POST needs a session and its CSRF token, like every action of the panel
(:mod:`cellctl.hmi.app`), and goes to the daemon ``on_behalf_of`` the user: the
daemon checks the user's own groups (home, jog, force and the maintenance and
manual modes need ``cellctl-maint``), so a viewer's forged request is refused
by the daemon itself.

The hold-to-run jog: the deadman is the held button
----------------------------------------------------

While a jog button is held, the page sends a keep-alive every
:data:`KEEPALIVE_PERIOD_S` (``{"hold": ID, "seq": N, "joint": "S1",
"speed_deg_s": 5}``, or ``"axis"``, ``"frame"`` and ``"direction"`` for a
Cartesian jog); ``ID`` is new for every press and ``N`` counts from 0.  The
:class:`Pendant` turns each keep-alive that reaches the panel into at most one
request to the daemon, at once, and never sends one by itself:

- a keep-alive that waited in the panel longer than :data:`MAX_LATE_S` is
  dropped (the daemon's deadman decides), one out of order (``seq``) too;
- a hold ends, and every later keep-alive of it is refused, when the page says
  the button was let go (``jog_stop``), when the daemon refuses a keep-alive,
  when two keep-alives arrive more than :data:`MAX_KEEPALIVE_GAP_S` apart (the
  deadman may have stopped the arm: a new press starts it again, never a late
  keep-alive), or when the same session presses another button;
- a ``jog_stop`` goes to the daemon's stop socket after any keep-alive of the
  hold still on its way (so it can never be overtaken by one).

A joint jog is the daemon's continuous jog: each keep-alive is a ``jog_joint``
with ``speed_deg_s``, and without one for 200 ms (``jog.keepalive_timeout_s``)
the daemon decelerates the arm by itself.  So letting go of the button, closing
the tab or losing the network stops the arm within that deadman time of the
last keep-alive that reached the panel, plus at most :data:`MAX_LATE_S`.

A Cartesian jog: the daemon's Cartesian jog is incremental (``jog_cart``, a step
that runs to its end), so a held Cartesian button moves in steps of
:data:`CART_STEP_MM` (or :data:`CART_STEP_DEG` about z): a keep-alive starts the
next step once the last one has ended.  Letting go ends the motion at the end of
the step under way, at most one step later.

>>> view = maintenance_view({"state": "Stopped", "unit_mode": "Maintenance", "joints_deg": {"S1": 1.5},
...                          "homed": {"S1": True}, "motion": "idle"}, {"outputs": {"vacuum_1": False}})
>>> view["joints_deg"], view["homed"], view["outputs"], view["pendant"]["keepalive_ms"]
({'S1': 1.5}, {'S1': True}, {'vacuum_1': False}, 100)
"""

from __future__ import annotations

import asyncio
import json
import math
import re
import threading
import time
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args

from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Route

from cellctl.daemon.client import ControlClient, stop_socket_path
from cellctl.daemon.protocol import MAX_JOG_SPEED_DEG_S, NAME_PATTERN, UNIT_MODES, JogCartesianRequest
from cellctl.errors import CellError
from cellctl.hmi.app import (
    _NO_STORE,
    COOKIE,
    HTTP_FOR_CODE,
    KEEPALIVE_S,
    MAX_ACTIONS,
    STATIC,
    _error,
    _json_body,
    _same_origin,
    _send,
)
from cellctl.hmi.auth import Session, SessionStore
from cellctl.hmi.hub import Hub
from cellctl.logs import get_logger

log = get_logger("hmi.maintenance")

#: The page's keep-alive period while a jog button is held (s): half the daemon's 200 ms deadman.
KEEPALIVE_PERIOD_S = 0.1
#: A keep-alive that waited in the panel longer than this is dropped, not forwarded (s).
MAX_LATE_S = 0.05
#: Two keep-alives of a hold further apart than this end the hold (s): the daemon's deadman time.
MAX_KEEPALIVE_GAP_S = 0.2
#: A keep-alive's daemon request gets no reply within this: the connection is closed, the hold ends (s).
KEEPALIVE_REPLY_S = 1.0
#: The keep-alives' connection is opened again after this long unused (the daemon closes one idle
#: for 600 s, and a keep-alive is never sent twice to find out).
RECONNECT_IDLE_S = 60.0
#: One step of a held Cartesian jog button.
CART_STEP_MM = 2.0
CART_STEP_DEG = 1.0
#: The maintenance stream's poll period (s): only while a maintenance page is open.
PERIOD_S = 0.25
#: Holds remembered (ended ones too, so that their late keep-alives are refused): bounded memory.
MAX_HOLDS = 64
HOLD_PATTERN = r"^[A-Za-z0-9_-]{8,64}$"
#: The Cartesian axes and frames of the control API's ``jog_cart`` (its default frame first).
AXES = get_args(JogCartesianRequest.model_fields["axis"].annotation)
FRAMES = tuple(sorted(get_args(JogCartesianRequest.model_fields["frame"].annotation),
                      key=lambda frame: frame != JogCartesianRequest.model_fields["frame"].default))


def pendant_settings() -> dict[str, Any]:
    """What the page needs to drive the pendant (sent with every view: one value in one place)."""
    return {"keepalive_ms": round(KEEPALIVE_PERIOD_S * 1000), "max_speed_deg_s": MAX_JOG_SPEED_DEG_S,
            "cart_step_mm": CART_STEP_MM, "cart_step_deg": CART_STEP_DEG, "axes": list(AXES),
            "frames": list(FRAMES)}


def maintenance_view(status: dict[str, Any], io: dict[str, Any] | None) -> dict[str, Any]:
    """What the maintenance page shows, from the daemon's ``status`` and ``io`` (nothing else)."""
    io = io or {}
    return {
        "connected": True,
        "state": status.get("state"),
        "unit_mode": status.get("unit_mode"),
        "joints_deg": status.get("joints_deg") or {},
        "homed": status.get("homed") or {},
        "homing_joints": status.get("homing_joints") or {},
        "homing_error": status.get("homing_error") or "",
        "tool_pose": status.get("tool_pose"),
        "motion": status.get("motion") or "",
        "motion_detail": status.get("motion_detail") or "",
        "motion_error": status.get("motion_error") or "",
        "drives_enabled": status.get("drives_enabled"),
        "jog": status.get("jog") or {},
        "inputs": io.get("inputs"),
        "outputs": io.get("outputs") or {},
        "dry_run": io.get("dry_run"),
        "pendant": pendant_settings(),
    }


class MaintenanceHub(Hub):
    """The maintenance stream's poll loop: ``status`` and ``io`` every :data:`PERIOD_S`, shared by
    every open maintenance page, and running only while one is open (the overview's
    :class:`~cellctl.hmi.hub.Hub` stays as it is for the panel's other tabs)."""

    #: Until the first poll of a newly started loop has answered.
    IDLE = {"connected": False, "waiting": True, "error": "not asked yet"}

    def __init__(self, socket: str | Path, *, period_s: float = PERIOD_S) -> None:
        super().__init__(socket, period_s=period_s)
        self._task: asyncio.Task | None = None

    def subscribe(self) -> asyncio.Queue:
        if self._task is None or self._task.done():
            self.latest = dict(self.IDLE)  # never a view from the last time a page was open
            self._task = asyncio.create_task(self.run(), name="cellctl-hmi-maintenance")
        return super().subscribe()

    async def run(self) -> None:
        """Poll while anyone listens; then end by itself (no cancellation: the worker thread
        of a poll under way would still be using the connection)."""
        self._loop = asyncio.get_running_loop()
        try:
            while self._subscribers:
                self.publish(await asyncio.to_thread(self.poll))
                await asyncio.sleep(self.period_s)
        finally:
            self.close()

    def poll(self) -> dict[str, Any]:
        try:
            if self._client is None:
                self._client = ControlClient(self.socket, timeout_s=self.timeout_s)
                self._client.connect()
            status = self._client.call({"cmd": "status"})["status"]
            io = self._client.call({"cmd": "io"})["io"]
            self.polls += 2
        except (CellError, OSError, KeyError, TypeError) as err:
            self.close()
            return {"connected": False, "error": str(err) or type(err).__name__}
        return maintenance_view(status, io)


@dataclass
class _Hold:
    """One press of a jog button."""

    session: str  # the session's token: a hold belongs to the page that pressed
    user: str
    target: tuple[Any, ...]  # ("joint", name, speed) or ("cart", axis, frame, direction)
    seq: int = -1
    last_at: float | None = None  # arrival of the last keep-alive forwarded
    ended: str = ""  # why it ended ("" while held)
    in_flight: int = 0  # keep-alives on their way to the daemon
    step_serial: int | None = None  # the Cartesian step under way


class Pendant:
    """The hold-to-run jog (see the module docstring): keep-alives in, daemon requests out."""

    def __init__(self, socket: str | Path, *, clock=time.monotonic) -> None:
        self.socket = Path(socket)
        self.clock = clock
        self._holds: OrderedDict[str, _Hold] = OrderedDict()
        self._state = threading.Condition()  # the holds' bookkeeping (never held during a request)
        self._wire = threading.Lock()  # the keep-alives' connection
        self._client: ControlClient | None = None
        self._used_at = 0.0

    # -- from the page ---------------------------------------------------------------

    def keepalive(self, session: Session, hold_id: str, seq: int, target: tuple[Any, ...],
                  arrived: float) -> dict[str, Any]:
        """One keep-alive that reached the panel at ``arrived`` (blocking: a worker thread)."""
        with self._state:
            hold = self._holds.get(hold_id)
            if hold is None:
                if seq != 0:  # a hold forgotten (or never seen) is not revived by a late keep-alive
                    return _refused("late", "this press is not known (or over): let go and press again")
                for other in self._holds.values():
                    if other.session == session.token and not other.ended:
                        other.ended = "another jog button was pressed"
                hold = self._holds[hold_id] = _Hold(session.token, session.user, target)
                while len(self._holds) > MAX_HOLDS:
                    self._holds.popitem(last=False)
            if hold.session != session.token:
                return _refused("refused", "this press belongs to another page")
            if hold.ended:
                return _refused("refused", f"the jog has ended ({hold.ended}): let go and press again")
            if seq <= hold.seq:
                return _refused("late", f"keep-alive {seq} out of order (after {hold.seq}): dropped")
            if target != hold.target:
                hold.ended = "the jog changed during the press"
                return _refused("refused", f"the jog has ended ({hold.ended}): let go and press again")
            now = self.clock()
            if now - arrived > MAX_LATE_S:
                return _refused("late", f"keep-alive {seq} waited {1000 * (now - arrived):.0f} ms in the panel: "
                                        "dropped (the deadman decides)")
            if hold.last_at is not None and arrived - hold.last_at > MAX_KEEPALIVE_GAP_S:
                hold.ended = (f"no keep-alive for {1000 * (arrived - hold.last_at):.0f} ms, more than the "
                              f"{1000 * MAX_KEEPALIVE_GAP_S:.0f} ms deadman")
                return _refused("refused", f"the jog has ended ({hold.ended}): let go and press again")
            hold.seq, hold.last_at = seq, arrived
            hold.in_flight += 1
        try:
            reply = self._forward(hold)
        finally:
            with self._state:
                hold.in_flight -= 1
                self._state.notify_all()
        if not reply.get("ok"):
            with self._state:
                hold.ended = hold.ended or str(reply.get("error") or "refused by the daemon")
        return reply

    def stop(self, session: Session, hold_id: str | None) -> dict[str, Any]:
        """The button was let go (or the page hidden): end the hold, then ``jog_stop`` once no
        keep-alive of it is on its way (blocking: a worker thread)."""
        if hold_id is not None:
            with self._state:
                hold = self._holds.get(hold_id)
                if hold is None:  # released before its first keep-alive arrived: refuse that one
                    hold = self._holds[hold_id] = _Hold(session.token, session.user, (), ended="released")
                    while len(self._holds) > MAX_HOLDS:
                        self._holds.popitem(last=False)
                elif hold.session == session.token:
                    hold.ended = hold.ended or "released"
                    self._state.wait_for(lambda: hold.in_flight == 0, KEEPALIVE_REPLY_S)
        request = {"cmd": "jog_stop", "on_behalf_of": session.user}
        # jog_stop returns once the arm is at rest (the daemon's controlled stop, at most 3 s).
        reply = _send(stop_socket_path(self.socket), request)
        if not reply.get("ok") and reply.get("code") == "unavailable":  # no stop socket: the control socket
            reply = _send(self.socket, request)
        return reply

    # -- to the daemon ---------------------------------------------------------------

    def _forward(self, hold: _Hold) -> dict[str, Any]:
        kind = hold.target[0]
        if kind == "joint":
            _, joint, speed = hold.target
            return self._request({"cmd": "jog_joint", "joint": joint, "speed_deg_s": speed,
                                  "on_behalf_of": hold.user})
        _, axis, frame, direction = hold.target
        if hold.step_serial is not None:
            done = self._request({"cmd": "wait", "serial": hold.step_serial, "timeout_s": 0.001})
            outcome = done.get("outcome")
            if not done.get("ok") or outcome not in ("timeout", "done"):
                return {"ok": False, "code": "refused",
                        "error": done.get("reason") or done.get("error") or f"the step {outcome}"}
            if outcome == "timeout":  # the step under way goes on; the next starts once it has ended
                return {"ok": True, "step": "running", "serial": hold.step_serial}
        step = direction * (CART_STEP_DEG if axis == "rz" else CART_STEP_MM)
        reply = self._request({"cmd": "jog_cart", "axis": axis, "step": step, "frame": frame,
                               "on_behalf_of": hold.user})
        if reply.get("ok"):
            hold.step_serial = int(reply["serial"])
            reply = {**reply, "step": "started"}
        return reply

    def _request(self, request: dict[str, Any]) -> dict[str, Any]:
        """On the keep-alives' own connection (one, kept open: 10 requests a second)."""
        with self._wire:
            if self._client is not None and self.clock() - self._used_at > RECONNECT_IDLE_S:
                self.close()
            self._used_at = self.clock()
            try:
                if self._client is None:
                    self._client = ControlClient(self.socket, timeout_s=KEEPALIVE_REPLY_S)
                    self._client.connect()
                return self._client.request(request)
            except (CellError, OSError) as err:
                self.close()
                return {"ok": False, "code": "unavailable", "error": str(err) or type(err).__name__}

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None


def _refused(code: str, reason: str) -> dict[str, Any]:
    return {"ok": False, "code": code, "error": reason}


#: The daemon's refusal codes, and the pendant's own: ``late``, a keep-alive dropped.
HTTP_FOR_PENDANT = {**HTTP_FOR_CODE, "late": 409}


def _reply(reply: dict[str, Any]) -> JSONResponse:
    """The daemon's (or the pendant's) reply, with the HTTP status of its refusal code."""
    status = 200 if reply.get("ok") else HTTP_FOR_PENDANT.get(str(reply.get("code")), 500)
    return JSONResponse(reply, status_code=status)


def _shutting_down(ending: asyncio.Queue) -> bool:
    """Whether the overview's hub told its streams to end (``None``; its overviews are dropped)."""
    while not ending.empty():
        if ending.get_nowait() is None:
            return True
    return False


def _jog_target(body: dict[str, Any]) -> tuple[Any, ...] | str:
    """The keep-alive's motion, or why it is not one."""
    if "joint" in body:
        joint, speed = body.get("joint"), body.get("speed_deg_s")
        if not isinstance(joint, str) or not re.fullmatch(NAME_PATTERN, joint):
            return "joint must be a joint name (S1 … W2)"
        if isinstance(speed, bool) or not isinstance(speed, (int, float)) or not math.isfinite(speed) \
                or not 0 < abs(speed) <= MAX_JOG_SPEED_DEG_S:
            return f"speed_deg_s must be a number, not 0, within ±{MAX_JOG_SPEED_DEG_S:g}"
        return ("joint", joint, float(speed))
    axis, frame, direction = body.get("axis"), body.get("frame", "world"), body.get("direction")
    if axis not in AXES or frame not in FRAMES or direction not in (-1, 1) or isinstance(direction, bool):
        return f"give joint and speed_deg_s, or axis ({', '.join(AXES)}), frame ({', '.join(FRAMES)}) and direction (-1 or 1)"
    return ("cart", axis, frame, direction)


def maintenance_routes(socket: str | Path, hub: Hub, sessions: SessionStore) -> list[Route]:
    """The page, its stream and its actions, for :func:`cellctl.hmi.app.create_app`; ``hub`` is the
    overview's (its end at shutdown ends the maintenance streams too)."""
    maint_hub = MaintenanceHub(socket)
    pendant = Pendant(socket)
    # The keep-alives' own threads: never queued behind the hub's polls or a slow action.
    keepalives = ThreadPoolExecutor(max_workers=2, thread_name_prefix="cellctl-hmi-pendant")
    actions = asyncio.Semaphore(MAX_ACTIONS)

    def actor(request: Request) -> tuple[Session | None, Response | None]:
        session = sessions.get(request.cookies.get(COOKIE))
        if session is None:
            return None, _error(401, "log in first: every action needs a login")
        if not _same_origin(request) or not sessions.valid_csrf(session, request.headers.get("x-csrf-token")):
            log.warning("maintenance action refused: CSRF", user=session.user)
            return None, _error(403, "missing or wrong CSRF token")
        return session, None

    async def send(session: Session, request: dict[str, Any]) -> Response:
        async with actions:
            reply = await asyncio.to_thread(_send, socket, {**request, "on_behalf_of": session.user})
        return _reply(reply)

    async def page(request: Request) -> Response:
        return FileResponse(str(STATIC / "maint.html"), headers=_NO_STORE)

    async def events(request: Request) -> Response:
        if sessions.get(request.cookies.get(COOKIE)) is None:
            return _error(401, "log in first (on the overview) to see the maintenance page")
        queue = maint_hub.subscribe()
        ending = hub.subscribe()  # only for the panel's shutdown (None): the overviews are not sent here

        async def stream():
            try:
                silent_s = 0.0
                while not _shutting_down(ending):
                    try:
                        view = await asyncio.wait_for(queue.get(), 2 * PERIOD_S)
                    except asyncio.TimeoutError:
                        silent_s += 2 * PERIOD_S
                        if silent_s >= KEEPALIVE_S:
                            silent_s = 0.0
                            yield ": keep-alive\n\n"
                        continue
                    silent_s = 0.0
                    yield f"event: maint\ndata: {json.dumps(view, separators=(',', ':'), default=str)}\n\n"
            finally:
                maint_hub.unsubscribe(queue)
                hub.unsubscribe(ending)

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={**_NO_STORE, "X-Accel-Buffering": "no"})

    async def api_home(request: Request) -> Response:
        session, refusal = actor(request)
        if refusal is not None:
            return refusal
        body = await _json_body(request)
        joint = body.get("joint") if body else None
        if body is None or (joint is not None and (not isinstance(joint, str) or not re.fullmatch(NAME_PATTERN, joint))):
            return _error(400, "the body must be {\"joint\": NAME} or {\"joint\": null} (all joints)")
        return await send(session, {"cmd": "home", "joint": joint})

    async def api_jog(request: Request) -> Response:
        arrived = time.monotonic()
        session, refusal = actor(request)
        if refusal is not None:
            return refusal
        body = await _json_body(request)
        if body is None:
            return _error(400, "the body must be a JSON object")
        hold, seq = body.get("hold"), body.get("seq")
        if not isinstance(hold, str) or not re.fullmatch(HOLD_PATTERN, hold):
            return _error(400, "hold must be 8 to 64 characters of A-Z, a-z, 0-9, _ and -")
        if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq < 2**31:
            return _error(400, "seq must be a whole number from 0")
        target = _jog_target(body)
        if isinstance(target, str):
            return _error(400, target)
        loop = asyncio.get_running_loop()
        reply = await loop.run_in_executor(keepalives, pendant.keepalive, session, hold, seq, target, arrived)
        return _reply(reply)

    async def api_jog_stop(request: Request) -> Response:
        session, refusal = actor(request)
        if refusal is not None:
            return refusal
        body = await _json_body(request) or {}
        hold = body.get("hold")
        if hold is not None and (not isinstance(hold, str) or not re.fullmatch(HOLD_PATTERN, hold)):
            return _error(400, "hold must be 8 to 64 characters of A-Z, a-z, 0-9, _ and -")
        return _reply(await asyncio.to_thread(pendant.stop, session, hold))

    async def api_force(request: Request) -> Response:
        session, refusal = actor(request)
        if refusal is not None:
            return refusal
        body = await _json_body(request) or {}
        name, on = body.get("name"), body.get("on")
        if not isinstance(name, str) or not re.fullmatch(NAME_PATTERN, name) or not isinstance(on, bool):
            return _error(400, "the body must be {\"name\": OUTPUT, \"on\": true|false}")
        return await send(session, {"cmd": "force_output", "name": name, "on": on})

    async def api_mode(request: Request) -> Response:
        session, refusal = actor(request)
        if refusal is not None:
            return refusal
        body = await _json_body(request) or {}
        if body.get("mode") not in UNIT_MODES:
            return _error(400, f"mode must be one of {', '.join(UNIT_MODES)}")
        return await send(session, {"cmd": "mode", "mode": body["mode"]})

    return [
        Route("/maint", page),
        Route("/maint/events", events),
        Route("/api/maint/home", api_home, methods=["POST"]),
        Route("/api/maint/jog", api_jog, methods=["POST"]),
        Route("/api/maint/jog_stop", api_jog_stop, methods=["POST"]),
        Route("/api/maint/force", api_force, methods=["POST"]),
        Route("/api/maint/mode", api_mode, methods=["POST"]),
    ]
