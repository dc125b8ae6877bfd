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

# v4: the outbox of the plant link (:mod:`cellctl.ledger.outbox`).  The
# triggers write an item's events, the cell's state changes and a closed box
# set's packing list into ``outbox`` inside the transaction that records them;
# the publisher deletes a row once the broker acknowledged it.  They write only
# while ``meta.outbox_limit`` is set (a cell with a broker); item events and
# exchanges are refused when that many are waiting, state changes are skipped
# (the retained state topic carries the latest one).
_V4 = """
CREATE TABLE outbox (
    seq      INTEGER PRIMARY KEY AUTOINCREMENT,
    event_id TEXT NOT NULL UNIQUE DEFAULT (lower(hex(randomblob(16)))),
    event    TEXT NOT NULL,
    item_id  TEXT,
    at       TEXT NOT NULL,
    fields   TEXT NOT NULL DEFAULT '{}'
);
CREATE TRIGGER outbox_item_event AFTER INSERT ON item_events
WHEN (SELECT value FROM meta WHERE key = 'outbox_limit') IS NOT NULL
 AND (NEW.from_state IS NULL OR NEW.from_state = 'needs_attention'
      OR NEW.to_state IN ('placed', 'rejected', 'needs_attention'))
BEGIN
    SELECT RAISE(ABORT, 'outbox full: the broker has not acknowledged outbox_limit events; nothing more is recorded until it does')
    WHERE (SELECT count(*) FROM outbox) >= (SELECT CAST(value AS INTEGER) FROM meta WHERE key = 'outbox_limit');
    INSERT INTO outbox(event, item_id, at, fields)
    SELECT CASE WHEN NEW.from_state IS NULL THEN 'recorded'
                WHEN NEW.from_state = 'needs_attention' THEN 'resolved'
                WHEN NEW.to_state = 'placed' THEN 'placed'
                WHEN NEW.to_state = 'rejected' THEN 'rejected'
                ELSE 'flagged' END,
           NEW.item_id, NEW.at,
           CASE WHEN NEW.from_state IS NULL THEN '{}'
                WHEN NEW.from_state = 'needs_attention' THEN json_object(
                    'outcome', NEW.to_state, 'note', NEW.detail,
                    'box', CASE WHEN NEW.to_state = 'placed' THEN i.box END,
                    'box_set', CASE WHEN NEW.to_state = 'placed' THEN i.box_set END)
                WHEN NEW.to_state = 'placed' THEN json_object('box', i.box, 'box_set', i.box_set)
                ELSE json_object('reason', NEW.detail, 'step', NEW.step) END
    FROM items i WHERE i.item_id = NEW.item_id;
END;
CREATE TRIGGER outbox_box_set AFTER INSERT ON box_sets
WHEN (SELECT value FROM meta WHERE key = 'outbox_limit') IS NOT NULL AND NEW.box_set > 1
BEGIN
    SELECT RAISE(ABORT, 'outbox full: the broker has not acknowledged outbox_limit events; nothing more is recorded until it does')
    WHERE (SELECT count(*) FROM outbox) >= (SELECT CAST(value AS INTEGER) FROM meta WHERE key = 'outbox_limit');
    INSERT INTO outbox(event, item_id, at, fields) VALUES ('box_set_exchanged', NULL, NEW.started_at, json_object(
        'box_set', NEW.box_set - 1, 'next_box_set', NEW.box_set, 'note', NEW.note,
        'items', (SELECT json_group_array(json_object('item', item_id, 'box', box)) FROM
                  (SELECT item_id, box FROM items WHERE box_set = NEW.box_set - 1 AND state = 'placed'
                   ORDER BY box, item_id)),
        'unconfirmed', (SELECT json_group_array(json_object('item', item_id, 'box', box)) FROM
                  (SELECT item_id, box FROM items WHERE box_set = NEW.box_set - 1 AND state = 'needs_attention'
                   ORDER BY box, item_id))));
END;
CREATE TRIGGER outbox_transition AFTER INSERT ON transitions
WHEN (SELECT value FROM meta WHERE key = 'outbox_limit') IS NOT NULL
 AND (SELECT count(*) FROM outbox) < (SELECT CAST(value AS INTEGER) FROM meta WHERE key = 'outbox_limit')
BEGIN
    INSERT INTO outbox(event, item_id, at, fields) VALUES ('state', NULL, NEW.at, json_object(
        'from', NEW.from_name, 'to', NEW.to_name, 'state_current', NEW.to_state, 'command', NEW.command,
        'unit_mode', NEW.unit_mode, 'source', NEW.source, 'reason', NEW.reason));
END;
"""

MIGRATIONS: tuple[str, ...] = (_V1, _V2, _V3, _V4)
SCHEMA_VERSION = len(MIGRATIONS)
