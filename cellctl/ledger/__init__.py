"""The item ledger (SQLite, WAL, synchronous=FULL) and the item lifecycle.

* :mod:`~cellctl.ledger.api` -- :class:`Ledger`: items, photos and models
  (path + SHA-256), recognitions, pick/place steps, boxes, PackML transitions;
  restart recovery (:meth:`Ledger.recover`).
* :mod:`~cellctl.ledger.records` -- the frozen records it hands out
  (:class:`ItemRecord`, :class:`StepRecord`, :class:`RecognitionRecord`).
* :mod:`~cellctl.ledger.database` -- the SQLite file: what is refused, the
  one-writer lock, migrations, write transactions (:class:`LedgerError`).
* :mod:`~cellctl.ledger.recorder` -- :class:`TransitionRecorder`, the machine
  listener that commits PackML transitions from its own thread.
* :mod:`~cellctl.ledger.lifecycle` -- the validated item states and steps.
* :mod:`~cellctl.ledger.schema` -- the schema version and its migrations.

The default file is ``$CELLCTL_LEDGER`` or ``var/ledger.sqlite3`` under the
working directory (:func:`default_ledger_path`).
"""

from __future__ import annotations

import os
from pathlib import Path

from cellctl.ledger.lifecycle import ItemState, ItemTransitionError
from cellctl.ledger.api import Ledger, sha256_file
from cellctl.ledger.database import LedgerError
from cellctl.ledger.records import ItemRecord, RecognitionRecord, StepRecord
from cellctl.ledger.recorder import TransitionRecorder


def default_ledger_path() -> Path:
    return Path(os.environ.get("CELLCTL_LEDGER") or "var/ledger.sqlite3")


__all__ = [
    "ItemRecord", "ItemState", "ItemTransitionError", "Ledger", "LedgerError", "RecognitionRecord",
    "StepRecord", "TransitionRecorder", "default_ledger_path", "sha256_file",
]
