"""The ledger's SQLite schema and its migrations.

The file identifies itself with ``PRAGMA application_id`` (:data:`APPLICATION_ID`,
the bytes "CELL") so that a foreign SQLite file is refused before anything is
written to it, and keeps its schema version in ``PRAGMA user_version``.
:data:`MIGRATIONS` ``[n]`` takes a database from version ``n`` to ``n + 1``;
each runs in its own transaction together with the version bump, so a power
cut in the middle of a migration leaves the old version intact.

>>> SCHEMA_VERSION == len(MIGRATIONS)
True
>>> APPLICATION_ID.to_bytes(4, "big")
b'CELL'
"""

from __future__ import annotations

APPLICATION_ID = int.from_bytes(b"CELL", "big")

_V1 = """
CREATE TABLE meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE items (
    item_id          TEXT PRIMARY KEY,
    state            TEXT NOT NULL,
    arrived_at       TEXT NOT NULL,
    updated_at       TEXT NOT NULL,
    finished_at      TEXT,
    photo_path       TEXT,
    photo_sha256     TEXT,
    model_path       TEXT,
    model_sha256     TEXT,
    box              TEXT,
    reject_reason    TEXT,
    attention_step   TEXT,
    attention_reason TEXT,
    attention_check  TEXT
);
CREATE TABLE steps (
    id          INTEGER PRIMARY KEY,
    item_id     TEXT NOT NULL REFERENCES items(item_id),
    step        TEXT NOT NULL,
    attempt     INTEGER NOT NULL,
    started_at  TEXT NOT NULL,
    finished_at TEXT,
    outcome     TEXT,
    detail      TEXT NOT NULL DEFAULT '',
    UNIQUE (item_id, step, attempt)
);
CREATE TABLE recognitions (
    id            INTEGER PRIMARY KEY,
    item_id       TEXT NOT NULL REFERENCES items(item_id),
    iteration     INTEGER NOT NULL,
    x_mm          REAL NOT NULL,
    y_mm          REAL NOT NULL,
    z_mm          REAL NOT NULL,
    theta_deg     REAL NOT NULL,
    fitness       REAL NOT NULL,
    found         INTEGER NOT NULL,
    elapsed_ms    REAL,
    recognized_at TEXT NOT NULL
);
CREATE TABLE item_events (
    id         INTEGER PRIMARY KEY,
    item_id    TEXT NOT NULL REFERENCES items(item_id),
    at         TEXT NOT NULL,
    from_state TEXT,
    to_state   TEXT NOT NULL,
    step       TEXT,
    detail     TEXT NOT NULL DEFAULT ''
);
CREATE TABLE transitions (
    id         INTEGER PRIMARY KEY,
    at         TEXT NOT NULL,
    sequence   INTEGER NOT NULL,
    from_state INTEGER NOT NULL,
    to_state   INTEGER NOT NULL,
    from_name  TEXT NOT NULL,
    to_name    TEXT NOT NULL,
    command    TEXT,
    unit_mode  TEXT NOT NULL,
    source     TEXT NOT NULL,
    reason     TEXT NOT NULL DEFAULT ''
);
CREATE INDEX steps_by_item ON steps(item_id);
CREATE INDEX recognitions_by_item ON recognitions(item_id);
CREATE INDEX item_events_by_item ON item_events(item_id);
"""

# v2: controller sessions, so that the transition log and the restart
# recovery say which run of the controller did what.
_V2 = """
CREATE TABLE sessions (
    session_id      INTEGER PRIMARY KEY,
    started_at      TEXT NOT NULL,
    pid             INTEGER NOT NULL,
    recovered_items INTEGER NOT NULL DEFAULT 0
);
ALTER TABLE items ADD COLUMN attention_session INTEGER REFERENCES sessions(session_id);
ALTER TABLE transitions ADD COLUMN session_id INTEGER REFERENCES sessions(session_id);
CREATE INDEX items_by_state ON items(state);
"""

# v3: box sets.  The rack holds one set of boxes; when the operator ships a
# full set and puts in empty boxes (``cellctl boxes exchange``) a new set
# starts, and an item's box is named together with the set it belongs to.
# Set 1 starts with the ledger.
_V3 = """
CREATE TABLE box_sets (
    box_set    INTEGER PRIMARY KEY,
    started_at TEXT NOT NULL,
    session_id INTEGER REFERENCES sessions(session_id),
    note       TEXT NOT NULL DEFAULT ''
);
INSERT INTO box_sets(box_set, started_at, note) VALUES (1, coalesce(
    (SELECT value FROM meta WHERE key = 'created_at'), strftime('%Y-%m-%dT%H:%M:%fZ', 'now')), 'first box set');
ALTER TABLE items ADD COLUMN box_set INTEGER REFERENCES box_sets(box_set);
UPDATE items SET box_set = 1 WHERE box IS NOT NULL;
"""

MIGRATIONS: tuple[str, ...] = (_V1, _V2, _V3)
SCHEMA_VERSION = len(MIGRATIONS)
