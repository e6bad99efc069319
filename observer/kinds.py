"""The estimators by name, apart from their kernels: the configuration names them without importing numba."""

from __future__ import annotations

import enum


class ObserverKind(enum.StrEnum):
    """The estimators; the values are the configuration's ``observer.run`` entries and the logs' field prefixes
    (a StrEnum: a member is the very string that is written, read and used as a key)."""

    PROPOSED = "proposed"
    CONVENTIONAL = "conventional"
    RIGID = "rigid"
    LUENBERGER = "luenberger"
