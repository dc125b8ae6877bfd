"""Record PackML transitions in the ledger from a thread of their own.

:meth:`Ledger.record_transition` commits with ``synchronous=FULL`` (an fsync,
milliseconds on an SSD, tens on a slow card).  A machine listener runs in
whichever thread made the transition -- possibly the 5 ms interlock loop -- so
the listener only queues the transition and this recorder's thread
(``cellctl-ledger-transitions``) commits it, in order.  The transition log is
an audit trail, not a precondition of a physical step, so this short delay
is acceptable; item records stay synchronous.

>>> from cellctl.supervisor.packml import PackMLMachine
>>> import tempfile, pathlib
>>> folder = tempfile.TemporaryDirectory()
>>> ledger = Ledger.open(pathlib.Path(folder.name) / "ledger.sqlite3")
>>> machine = PackMLMachine()
>>> with TransitionRecorder(ledger) as recorder:
...     remove = machine.add_listener(recorder)
...     _ = machine.command("reset")
>>> [row["to_name"] for row in ledger.transitions()]
['Resetting']
>>> ledger.close(); folder.cleanup()
"""

from __future__ import annotations

import queue
import threading
from typing import Any

from cellctl.errors import CellError, SupervisorError
from cellctl.ledger.api import Ledger
from cellctl.logs import get_logger

log = get_logger("ledger.recorder")

_STOP = object()


class TransitionRecorder:
    """A machine listener (``machine.add_listener(recorder)``) that commits in its own thread."""

    def __init__(self, ledger: Ledger, *, name: str = "cellctl-ledger-transitions") -> None:
        self.ledger = ledger
        self._queue: queue.Queue[Any] = queue.Queue()
        self._name = name
        self._thread: threading.Thread | None = None
        self.failures = 0
        self.recorded = 0

    def __call__(self, transition: Any) -> None:
        self._queue.put(transition)

    def start(self) -> "TransitionRecorder":
        if self._thread is not None:
            raise SupervisorError("transition recorder already started")
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()
        return self

    def close(self, timeout_s: float = 5.0) -> None:
        """Commit everything queued, then stop the thread."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._queue.put(_STOP)
        thread.join(timeout_s)
        if thread.is_alive():
            raise SupervisorError(f"transition recorder did not finish within {timeout_s} s")

    def __enter__(self) -> "TransitionRecorder":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self) -> None:
        while True:
            transition = self._queue.get()
            if transition is _STOP:
                return
            try:
                self.ledger.record_transition(transition)
                self.recorded += 1
            except CellError as err:  # keep recording the next ones
                self.failures += 1
                log.error("transition_not_recorded", sequence=getattr(transition, "sequence", None), error=str(err))
