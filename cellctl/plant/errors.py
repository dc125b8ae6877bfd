"""The plant package's one error of its own (the rest are :mod:`cellctl.errors`)::

    CellError
    └── PlantError      the broker could not be read (unreachable, refused, silent)

Sections and missing libraries are :class:`~cellctl.errors.ConfigError`.
"""

from __future__ import annotations

from cellctl.errors import CellError


class PlantError(CellError):
    """The plant view could not read the broker; the message says which and why."""
