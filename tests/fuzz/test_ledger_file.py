"""The ledger file damaged on disk (``cellctl.ledger.Ledger``).

A real ledger (items in several states, steps, a recognition) is written,
then its bytes are mutated: flipped bytes in the header and in pages, cut
files, zeroed or repeated pages, random bytes.  Opening it read-only and
listing the items (``cellctl items``), and opening it read-write with
recovery (the controller's start-up) must give the records or
:class:`~cellctl.ledger.LedgerError` (an InputError, exit code 2) —
never sqlite3's exceptions or a ValueError from a state name that is not one.
"""

from __future__ import annotations

import gzip
import sqlite3
import tempfile
from pathlib import Path

from hypothesis import example, given
from hypothesis import strategies as st

from cellctl.errors import InputError
from cellctl.ledger import Ledger
from tests.fuzz.budget import fuzz_settings

PAGE = 4096


def _build() -> tuple[bytes, list[dict]]:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "ledger.sqlite3"
        photo, model = Path(folder) / "p.png", Path(folder) / "m.npz"
        photo.write_bytes(b"photo")
        model.write_bytes(b"model")
        with Ledger.open(path) as book:
            for number in range(6):
                item = f"item-{number}"
                book.add_item(item)
                if number >= 1:
                    book.begin_step(item, "model")
                if number >= 2:
                    book.record_model(item, photo_path=photo, model_path=model)
                    book.end_step(item, "model", ok=True)
                    book.begin_step(item, "index")
                if number >= 3:
                    book.end_step(item, "index", ok=True)
                    book.begin_step(item, "recognize")
                    book.record_recognition(item, x_mm=1.0, y_mm=2.0, z_mm=680.0, theta_deg=5.0, fitness=0.9,
                                            found=True, elapsed_ms=40.0)
                if number == 4:
                    book.reject(item, "fuzz")
            listed = book.items_as_dicts()
        return path.read_bytes(), listed


VALID, VALID_ITEMS = _build()


@st.composite
def damaged(draw) -> bytes:
    data = bytearray(VALID)
    pages = len(data) // PAGE
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["flip-header", "flip", "flip-page", "cut", "zero-page", "repeat-page", "random"]))
        if kind == "flip-header":  # the 100-byte database header
            at = draw(st.integers(16, 99))
            if at < len(data):
                data[at] ^= draw(st.integers(1, 255))
        elif kind == "flip" and data:
            at = draw(st.integers(0, len(data) - 1))
            data[at] ^= draw(st.integers(1, 255))
        elif kind == "flip-page":  # many bytes of one page: a torn write
            page = draw(st.integers(0, max(0, pages - 1)))
            for at in draw(st.lists(st.integers(0, PAGE - 1), min_size=1, max_size=40)):
                if page * PAGE + at < len(data):
                    data[page * PAGE + at] ^= 0xFF
        elif kind == "cut":
            del data[draw(st.integers(0, len(data))):]
        elif kind in ("zero-page", "repeat-page") and pages > 1:
            page = draw(st.integers(1, pages - 1))
            source = bytes(PAGE) if kind == "zero-page" else data[draw(st.integers(0, pages - 1)) * PAGE:][:PAGE]
            data[page * PAGE : (page + 1) * PAGE] = source
        elif kind == "random":
            return draw(st.binary(max_size=600))
    return bytes(data)


def _check(path: Path, data: bytes) -> None:
    path.write_bytes(data)
    for stale in (path.with_name(path.name + suffix) for suffix in ("-wal", "-shm", ".lock")):
        stale.unlink(missing_ok=True)
    try:
        with Ledger.open(path, readonly=True) as book:
            listed = book.items_as_dicts()
            for record in listed:
                book.steps(record["item_id"])
                book.recognitions(record["item_id"])
            book.transitions()
        assert all(isinstance(r["item_id"], str) for r in listed)
    except InputError as err:
        assert str(err).startswith(str(path)) and "\n" not in str(err), str(err)
    try:
        with Ledger.open(path) as book:
            book.recover()
            book.items()
    except InputError as err:
        assert "\n" not in str(err), str(err)


def test_the_valid_ledger_lists_its_items(tmp_path):
    path = tmp_path / "ledger.sqlite3"
    path.write_bytes(VALID)
    with Ledger.open(path, readonly=True) as book:
        assert book.items_as_dicts() == VALID_ITEMS
    assert len(VALID_ITEMS) == 6 and len({r["state"] for r in VALID_ITEMS}) >= 3


def _with_sql(statement: str) -> bytes:
    """The valid ledger changed behind the ledger's back (what a damaged page can look like)."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "l.sqlite3"
        path.write_bytes(VALID)
        db = sqlite3.connect(path)
        with db:
            db.execute("PRAGMA ignore_check_constraints=ON")
            db.execute(statement)
        db.close()
        return path.read_bytes()


def _with_broken_schema() -> bytes:
    """The items table's SQL with an unterminated quote and a byte that is not UTF-8:
    SQLite's error message then does not decode (UnicodeDecodeError)."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "l.sqlite3"
        path.write_bytes(VALID)
        db = sqlite3.connect(path)
        db.execute("PRAGMA writable_schema=ON")
        rowid, sql = db.execute("SELECT rowid, sql FROM sqlite_master WHERE name='items'").fetchone()
        broken = sql.encode().replace(b"photo_sha256", b"`\xcb photo_sha256", 1)
        db.execute("UPDATE sqlite_master SET sql=CAST(? AS TEXT) WHERE rowid=?", (broken, rowid))
        db.commit()
        db.close()
        return path.read_bytes()


@fuzz_settings(120)
@given(damaged())
@example(VALID[:60] + (-3).to_bytes(4, "big", signed=True) + VALID[64:])  # user_version -3: MIGRATIONS[-3] IndexError
@example(_with_broken_schema())
# A damaged ledger (2.4 kB gzipped) whose item key index no longer
# finds an id of the table scan; items() raised ItemTransitionError("unknown item").
@example(gzip.decompress((Path(__file__).parent / "regressions" / "ledger-index-mismatch.sqlite3.gz").read_bytes()))
@example(VALID[:100])  # only the header
@example(VALID[: len(VALID) // 2])  # cut in the middle
@example(_with_sql("UPDATE items SET state='teleported' WHERE item_id='item-0'"))  # ItemState() raised ValueError
@example(_with_sql("UPDATE steps SET detail=CAST(X'ff6f64656c' AS TEXT) WHERE id=1"))  # not UTF-8: sqlite3.OperationalError on reading the steps
def test_a_damaged_ledger_is_read_or_refused(tmp_path, data):
    _check(tmp_path / "ledger.sqlite3", data)
