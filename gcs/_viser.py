"""Property writes to viser handles at the cost of the update message alone.

A viser handle casts every assigned value against its property's type hint (building numpy typing
aliases at each assignment) and compares it with the value it holds before it queues the update:
about 0.1 ms a write on this machine whatever the size, against 0.014 ms for the message itself. The
dashboard makes a handful of writes per update at 10 Hz, so that fixed cost was a third of an update
at 32 drones. `put` is for values the caller has already cast and knows to have changed (the
dashboard keeps its own record of what it sent): it stores the value in the handle's properties, as
the assignment would, and queues the same update message. It relies on viser's handle layout
(`_impl.props`, `_queue_update`); a handle without it (another viser, or a test's stand-in) gets the
ordinary assignment.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def put(handle, name: str, value: Any) -> None:
    """Assign `handle.name = value` without viser's cast and comparison.

    Args:
        handle: a viser scene node or GUI element handle.
        name: one of its properties (not a Python property such as a node's `position`: see `put_position`).
        value: already of the property's type (numpy arrays of its dtype; an array of another dtype is
            converted to the stored one). The caller must not change it afterwards.
    """
    impl = getattr(handle, "_impl", None)
    props = getattr(impl, "props", None)
    hints = getattr(handle, "_prop_hints", None) if props is not None else None
    if hints is None or name not in hints or getattr(impl, "removed", False) or _is_property(handle, name):
        setattr(handle, name, value)
        return
    if isinstance(value, np.ndarray):
        current = getattr(props, name, None)
        if isinstance(current, np.ndarray) and current.dtype != value.dtype:
            value = value.astype(current.dtype)
        # The stored copy is the one viser may later overwrite in place (a same-shape assignment);
        # the queued one stays as it was until it is sent.
        setattr(props, name, value.copy())
    else:
        setattr(props, name, value)
    handle._queue_update(name, value)
    handle._on_prop_assigned(name)


def put_position(handle, position: tuple[float, float, float]) -> None:
    """Move a scene node (`handle.position = position`) without viser's cast and comparison."""
    impl = getattr(handle, "_impl", None)
    api = getattr(impl, "api", None)
    current = getattr(impl, "position", None)
    if api is None or not isinstance(current, np.ndarray) or getattr(impl, "removed", False):
        handle.position = position
        return
    from viser import _messages

    value = tuple(float(x) for x in position)
    current[:] = value
    api._queue_scene_message(_messages.SetPositionMessage(impl.name, value))


_PROPERTIES: dict[tuple[type, str], bool] = {}


def _is_property(handle, name: str) -> bool:
    """Whether `name` is a Python property of the handle's class (its setter does more than store it)."""
    key = (type(handle), name)
    got = _PROPERTIES.get(key)
    if got is None:
        got = _PROPERTIES[key] = isinstance(getattr(type(handle), name, None), property)
    return got
