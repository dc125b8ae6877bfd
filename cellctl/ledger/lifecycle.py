"""The life of one item, as a validated state machine (pure logic, no I/O).

::

    arrived -> modelled -> at_pick -> recognized -> picking -> held -> placing -> placed
       any state before placed -> rejected(reason) | needs_attention(step, reason)
       picking -> at_pick (a failed pick: recognise again)
       placing -> held (a place abandoned before the release: the item still in the pads)
       held -> at_pick (put back on the belt where it was picked: recognise again)
       needs_attention -> placed | rejected | arrived (the operator decides)

The physical steps of the cycle open and close these transitions
(:data:`STEPS`): ``model`` (photo at the model station), ``index`` (the belt
moves the item to the pick station), ``recognize`` (stereo pair and GA),
``pick`` (descend, valves, vacuum, lift), ``place`` (move to the box,
release) and ``put_back`` (a controlled stop with no box for the held item:
down where it was picked, release, lift; or into the put-back station, which
rejects it).  For each step, :data:`ATTENTION_CHECK` says what the operator
must look at when the controller was interrupted in it.

>>> check_transition("item-1", ItemState.HELD, ItemState.PLACING)
>>> check_transition("item-1", ItemState.ARRIVED, ItemState.HELD)
Traceback (most recent call last):
...
cellctl.ledger.lifecycle.ItemTransitionError: item item-1: arrived -> held refused; from arrived: modelled, rejected, needs_attention
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass

from cellctl.errors import SupervisorError


class ItemTransitionError(SupervisorError):
    """An item transition or step that its current state does not allow."""


class ItemState(str, enum.Enum):
    ARRIVED = "arrived"
    MODELLED = "modelled"
    AT_PICK = "at_pick"
    RECOGNIZED = "recognized"
    PICKING = "picking"
    HELD = "held"
    PLACING = "placing"
    PLACED = "placed"
    REJECTED = "rejected"
    NEEDS_ATTENTION = "needs_attention"

    def __str__(self) -> str:
        return self.value

    @property
    def is_final(self) -> bool:
        return self in (ItemState.PLACED, ItemState.REJECTED)


I = ItemState
_OUT = (I.REJECTED, I.NEEDS_ATTENTION)

#: state -> the states it may go to.
ITEM_TRANSITIONS: Mapping[ItemState, tuple[ItemState, ...]] = {
    I.ARRIVED: (I.MODELLED, *_OUT),
    I.MODELLED: (I.AT_PICK, *_OUT),
    I.AT_PICK: (I.RECOGNIZED, *_OUT),
    I.RECOGNIZED: (I.PICKING, I.AT_PICK, *_OUT),
    I.PICKING: (I.HELD, I.AT_PICK, *_OUT),
    # A held item may still be rejected: the cycle drops it in the reject bin.
    I.HELD: (I.PLACING, I.AT_PICK, *_OUT),
    I.PLACING: (I.PLACED, I.HELD, I.NEEDS_ATTENTION),
    I.NEEDS_ATTENTION: (I.PLACED, I.REJECTED, I.ARRIVED),
    I.PLACED: (),
    I.REJECTED: (),
}


def check_transition(item_id: str, old: ItemState, new: ItemState) -> None:
    """Raise :class:`ItemTransitionError` unless ``old -> new`` is allowed."""
    allowed = ITEM_TRANSITIONS[old]
    if new not in allowed:
        names = ", ".join(s.value for s in allowed) or "none (final state)"
        raise ItemTransitionError(f"item {item_id}: {old.value} -> {new.value} refused; from {old.value}: {names}")


@dataclass(frozen=True)
class Step:
    name: str
    #: States in which the step may begin.
    requires: tuple[ItemState, ...]
    #: State while the step runs (None: unchanged).
    during: ItemState | None
    on_ok: ItemState | None
    #: State after a failed step (None: unchanged; the caller rejects or retries).
    on_fail: ItemState | None


STEPS: Mapping[str, Step] = {
    "model": Step("model", (I.ARRIVED,), None, I.MODELLED, None),
    "index": Step("index", (I.MODELLED,), None, I.AT_PICK, None),
    "recognize": Step("recognize", (I.AT_PICK, I.RECOGNIZED), None, I.RECOGNIZED, None),
    "pick": Step("pick", (I.RECOGNIZED,), I.PICKING, I.HELD, I.AT_PICK),
    # A release that is not confirmed leaves the item in an unknown place.
    "place": Step("place", (I.HELD,), I.PLACING, I.PLACED, I.NEEDS_ATTENTION),
    # Back on the belt at the pick station (at_pick: the next Start picks it again); a
    # release that is not confirmed leaves it in an unknown place, as for the place.
    "put_back": Step("put_back", (I.HELD,), None, I.AT_PICK, I.NEEDS_ATTENTION),
}

#: What the operator must check for an item interrupted in a step.
ATTENTION_CHECK: Mapping[str, str] = {
    "arrived": "the item is on the belt before the model station: check that it is there and lies flat",
    "model": "the item is at the model station: check that it is there; model it again or take it out",
    "modelled": "the item is between the model and the pick station: check where it is on the belt",
    "index": "the belt was indexing the item to the pick station: check where it is on the belt",
    "recognize": "the item should be at the pick station: check that it is there and was not moved",
    "pick": "the arm was picking the item: check whether it is on the suction pads or on the belt",
    "held": "the item is on the suction pads (valves kept open): put it into its box or back on the belt by hand",
    "place": "the arm was placing the item into box {box}: check whether it is in that box or still on the pads",
    "put_back": "the arm was putting the item back (on the belt at the pick station, or into the put-back "
                "station): check whether it lies there or is still on the pads",
}

#: Which step an item is "in" when it rests in a state with no step open.
STEP_OF_STATE: Mapping[ItemState, str] = {
    I.ARRIVED: "arrived",
    I.MODELLED: "modelled",
    I.AT_PICK: "recognize",
    I.RECOGNIZED: "recognize",
    I.PICKING: "pick",
    I.HELD: "held",
    I.PLACING: "place",
}


def attention_check(step: str, box: str | None) -> str:
    """The operator's instruction for ``step``.

    >>> attention_check("place", "B-17")
    'the arm was placing the item into box B-17: check whether it is in that box or still on the pads'
    """
    return ATTENTION_CHECK.get(step, "check the item").format(box=box or "(none assigned)")
