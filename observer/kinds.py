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
    INTEGRATED = "integrated"  # the link side re-integrating y2 alone (L1 = L2 = 0): the baseline that costs nothing
    LINK = "link"  # the link equation with J_l/k1 tracked online (observer.discrete.link)


# The paper's two observers, the linear one and the rigid baseline: the kinds built from a gain alone by
# observer.discrete.make_observer and checked against the paper's figures (integrated and link have tests of their own).
PAPER_KINDS = (ObserverKind.PROPOSED, ObserverKind.CONVENTIONAL, ObserverKind.RIGID, ObserverKind.LUENBERGER)
