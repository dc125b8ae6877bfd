"""The panel's web application (Starlette): pages, the event stream, the actions.

==========================  =======  =====================================================
path                        method   what
==========================  =======  =====================================================
``/``                       GET      the overview page (no login: like a stack light)
``/static/…``               GET      the page's script and style (shipped in the package)
``/events``                 GET      server-sent events: ``overview`` with the hub's JSON
``/api/overview``           GET      the hub's latest overview (JSON)
``/api/session``            GET      who is logged in, the level, the CSRF token, the
                                     level each command needs
``/api/login``              POST     ``{"user", "password"}`` → session cookie
``/api/logout``             POST     ends the session (CSRF)
``/api/command``            POST     ``{"cmd": "start"}`` → the daemon, on behalf of the
                                     user (session + ``X-CSRF-Token``)
``/maint``, ``/api/maint``  both     the maintenance page (:mod:`cellctl.hmi.maintenance`)
``/item``, ``/items``, …    both     the item, items and events pages (:mod:`cellctl.hmi.pages`)
==========================  =======  =====================================================

Every POST must come from the panel's own origin (``Origin`` header, when the
browser sends one, equal to the page's), and every action needs a session and
its CSRF token in ``X-CSRF-Token``: a forged request from another page has
neither (the cookie is ``SameSite=Strict`` and ``HttpOnly``).  The daemon then
checks the user's own groups (:mod:`cellctl.daemon.access`): the panel never
grants more than the user has.  Logins, good and failed, go to the daemon's
audit log (``{"cmd": "login"}``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
from importlib import resources
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from cellctl.daemon.access import COMMAND_LEVEL, GROUPS, Level, user_caller
from cellctl.daemon.client import AccessDeniedError, ControlClient, DaemonUnavailableError
from cellctl.daemon.protocol import PACKML_COMMANDS, USER_PATTERN
from cellctl.errors import CellError
from cellctl.hmi.auth import MAX_PASSWORD_CHARS, Authenticator, LoginGuard, SessionStore
from cellctl.hmi.hub import Hub
from cellctl.logs import get_logger

log = get_logger("hmi.app")

COOKIE = "cellctl_hmi"
#: The commands the panel offers (its buttons); the daemon decides whether they are valid now.
PANEL_COMMANDS = PACKML_COMMANDS
#: Actions in flight at once (each a short connection to the daemon).
MAX_ACTIONS = 4
#: Seconds between SSE keep-alive comments (proxies close silent streams).
KEEPALIVE_S = 15.0
MAX_BODY_BYTES = 4096
#: HTTP status for the daemon's refusal codes (cellctl.daemon.protocol.reply_error).
HTTP_FOR_CODE = {"denied": 403, "invalid": 400, "too_large": 400, "refused": 409, "unavailable": 503,
                 "timeout": 504}

STATIC = resources.files("cellctl.hmi") / "static"


def create_app(socket: str | Path, authenticator: Authenticator, *, sessions: SessionStore | None = None,
               period_s: float | None = None, secure_cookie: bool = False) -> Starlette:
    """The application for the daemon at ``socket``; the hub's loop runs for the app's lifetime."""
    hub = Hub(socket, **({"period_s": period_s} if period_s else {}))
    sessions = sessions or SessionStore()
    guard = LoginGuard()
    actions = asyncio.Semaphore(MAX_ACTIONS)

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette):
        task = asyncio.create_task(hub.run(), name="cellctl-hmi-hub")
        try:
            yield
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    def session_of(request: Request):
        return sessions.get(request.cookies.get(COOKIE))

    async def index(request: Request) -> Response:
        return FileResponse(str(STATIC / "index.html"), headers=_NO_STORE)

    async def api_overview(request: Request) -> Response:
        return JSONResponse(hub.latest, headers=_NO_STORE)

    async def events(request: Request) -> Response:
        queue = hub.subscribe()

        async def stream():
            try:
                while True:
                    try:
                        view = await asyncio.wait_for(queue.get(), KEEPALIVE_S)
                    except asyncio.TimeoutError:
                        yield ": keep-alive\n\n"
                        continue
                    if view is None:  # the panel is shutting down
                        return
                    yield f"event: overview\ndata: {json.dumps(view, separators=(',', ':'), default=str)}\n\n"
            finally:
                hub.unsubscribe(queue)

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={**_NO_STORE, "X-Accel-Buffering": "no"})

    async def api_session(request: Request) -> Response:
        session = session_of(request)
        needed = {cmd: COMMAND_LEVEL[cmd].name.lower() for cmd in PANEL_COMMANDS}
        if session is None:
            return JSONResponse({"user": None, "level": "none", "needs": needed}, headers=_NO_STORE)
        return JSONResponse({"user": session.user, "level": session.level.name.lower(), "csrf": session.csrf,
                             "needs": needed}, headers=_NO_STORE)

    async def api_login(request: Request) -> Response:
        if not _same_origin(request):
            return _error(403, "cross-origin login refused")
        body = await _json_body(request)
        if body is None:
            return _error(400, "the body must be a JSON object with user and password")
        user, password = body.get("user"), body.get("password")
        if not isinstance(user, str) or not isinstance(password, str) or not user or \
                len(user) > 64 or len(password) > MAX_PASSWORD_CHARS:
            return _error(400, "user and password must be non-empty text")
        remote = request.client.host if request.client else "?"
        wait = guard.locked(user, remote)
        if wait > 0:
            await _audit_login(socket, user, remote, ok=False)
            return _error(429, f"too many failed logins: try again in {wait:.0f} s")
        ok = bool(re.fullmatch(USER_PATTERN, user)) and await asyncio.to_thread(
            authenticator.authenticate, user, password)
        level = Level.NONE
        if ok:
            try:
                level = user_caller(user, 0).level
            except KeyError:
                ok = False
        if not ok:
            guard.failed(user, remote)
            await _audit_login(socket, user, remote, ok=False)
            log.warning("panel login failed", user=user, remote=remote)
            return _error(401, "login failed: wrong user name or password")
        if level is Level.NONE:  # the daemon would refuse every request of this user
            await _audit_login(socket, user, remote, ok=False)
            return _error(403, f"{user} is in none of the groups {', '.join(GROUPS.values())}: no panel login")
        guard.succeeded(user)
        await _audit_login(socket, user, remote, ok=True)
        session = sessions.create(user, level)
        log.info("panel login", user=user, level=level.name.lower(), remote=remote)
        response = JSONResponse({"user": user, "level": level.name.lower(), "csrf": session.csrf})
        response.set_cookie(COOKIE, session.token, httponly=True, samesite="strict", secure=secure_cookie,
                            max_age=int(sessions.max_s), path="/")
        return response

    async def api_logout(request: Request) -> Response:
        session = session_of(request)
        if session is None:
            return _error(401, "not logged in")
        if not _same_origin(request) or not sessions.valid_csrf(session, request.headers.get("x-csrf-token")):
            return _error(403, "missing or wrong CSRF token")
        sessions.end(session.token)
        response = JSONResponse({"ok": True})
        response.delete_cookie(COOKIE, path="/")
        return response

    async def api_command(request: Request) -> Response:
        session = session_of(request)
        if session is None:
            return _error(401, "log in first: every action needs a login")
        if not _same_origin(request) or not sessions.valid_csrf(session, request.headers.get("x-csrf-token")):
            log.warning("panel action refused: CSRF", user=session.user)
            return _error(403, "missing or wrong CSRF token")
        body = await _json_body(request)
        cmd = body.get("cmd") if body else None
        if cmd not in PANEL_COMMANDS:
            return _error(400, f"cmd must be one of {', '.join(PANEL_COMMANDS)}")
        async with actions:
            reply = await asyncio.to_thread(_send, socket, {"cmd": cmd, "on_behalf_of": session.user})
        if reply.get("ok"):
            return JSONResponse({"ok": True, "serial": reply.get("serial")})
        return JSONResponse(reply, status_code=HTTP_FOR_CODE.get(str(reply.get("code")), 500))

    from cellctl.hmi.maintenance import maintenance_routes  # it imports this module's helpers
    from cellctl.hmi.pages import page_routes  # it imports this module's helpers too

    routes = [
        Route("/", index),
        Route("/events", events),
        Route("/api/overview", api_overview),
        Route("/api/session", api_session),
        Route("/api/login", api_login, methods=["POST"]),
        Route("/api/logout", api_logout, methods=["POST"]),
        Route("/api/command", api_command, methods=["POST"]),
        *maintenance_routes(socket, hub, sessions),
        *page_routes(socket, hub, sessions, actions, COOKIE),
        Mount("/static", app=StaticFiles(directory=str(STATIC)), name="static"),
    ]
    app = Starlette(routes=routes, lifespan=lifespan)
    app.state.hub = hub
    app.state.sessions = sessions
    return app


_NO_STORE = {"Cache-Control": "no-store"}


def _error(status: int, reason: str) -> JSONResponse:
    return JSONResponse({"ok": False, "error": reason}, status_code=status)


def _same_origin(request: Request) -> bool:
    """No ``Origin`` (a non-browser client) or the panel's own."""
    origin = request.headers.get("origin")
    if origin is None:
        return True
    host = request.headers.get("host", "")
    return origin in (f"http://{host}", f"https://{host}")


async def _json_body(request: Request) -> dict[str, Any] | None:
    raw = b""
    async for chunk in request.stream():
        raw += chunk
        if len(raw) > MAX_BODY_BYTES:
            return None
    try:
        value = json.loads(raw or b"null")
    except ValueError:
        return None
    return value if isinstance(value, dict) else None


def _send(socket: str | Path, request: dict[str, Any]) -> dict[str, Any]:
    """One request on its own connection; the daemon's reply, or an ``unavailable`` one."""
    try:
        with ControlClient(socket) as client:
            return client.request(request)
    except (DaemonUnavailableError, AccessDeniedError) as err:
        code = "denied" if isinstance(err, AccessDeniedError) else "unavailable"
        return {"ok": False, "code": code, "error": str(err)}
    except (CellError, OSError) as err:
        return {"ok": False, "code": "unavailable", "error": str(err)}


async def _audit_login(socket: str | Path, user: str, remote: str, *, ok: bool) -> None:
    reply = await asyncio.to_thread(_send, socket, {"cmd": "login", "user": user, "remote": remote, "ok": ok})
    if not reply.get("ok"):
        log.error("panel login not in the audit log", user=user, ok=ok, error=reply.get("error"))
