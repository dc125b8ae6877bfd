"""The operator panel: ``cellctl hmi``, a web page beside the cell (Starlette + uvicorn).

A separate process and a client of the daemon's control socket like the CLI: the
daemon stays the only owner of the cell, and the panel keeps nothing that could
disagree with it -- what a browser sees is the daemon's last answer (or "no
daemon"), and every action is a request that the daemon checks against the
logged-in user's own groups (``on_behalf_of``, :mod:`cellctl.daemon.access`).

- :mod:`cellctl.hmi.hub`: ONE poll loop on the daemon, shared by every browser tab
  over server-sent events.
- :mod:`cellctl.hmi.auth`: logins (PAM, the cell PC's users), sessions that
  expire, a CSRF token per session, failed logins slowed down and audited.
- :mod:`cellctl.hmi.app`: the pages, the event stream and the action endpoints.
- :mod:`cellctl.hmi.server`: the listening address rules and uvicorn.

Errors: a refused listening address or TLS setting is an
:class:`~cellctl.errors.InputError` (exit 2); the daemon's errors
(:mod:`cellctl.daemon.client`) reach the browser as the daemon's reason.
"""
