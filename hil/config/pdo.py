"""``drives.pdo`` and ``drives.pdo_setup``: which PDO of each direction carries the cycle, and what it maps.

::

    drives:
      pdo_setup: configure          # or verify: the drive's mapping is fixed, only check it
      pdo:
        rpdo: {number: 1, objects: [controlword, target_torque]}
        tpdo: {number: 1, objects: [statusword, position_actual, torque_actual]}

The RPDO carries exactly controlword and target torque (the loop has nothing else to send), in either order;
the TPDO carries at least statusword, position actual and torque actual, and may carry more of
:data:`drivers.od.MAPPABLE` (ignored by the loop, at the cost of bus time). At most 8 bytes each.
"""

from __future__ import annotations

from drivers.od import MAPPABLE, PDO_COUNT, Mapped
from drivers.settings import RPDO_NEEDS, TPDO_NEEDS, PdoConfig, PdoMapping, PdoSetup
from hil.config.section import Section

_DEFAULT = PdoConfig()


def _objects(s: Section, default: tuple[Mapped, ...]) -> tuple[Mapped, ...]:
    names = s.raw("objects", [m.name for m in default])
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        s.fail(s.key("objects"), f"expected a list of object names, got {names!r}")
    for name in names:
        if name not in MAPPABLE:
            s.fail(s.key("objects"), f"unknown object {name!r} (one of: {', '.join(MAPPABLE)})")
    if len(set(names)) != len(names):
        s.fail(s.key("objects"), "lists an object twice")
    objects = tuple(MAPPABLE[n] for n in names)
    size = sum(m.dtype.size for m in objects)
    if size > 8:
        s.fail(s.key("objects"), f"{size} bytes do not fit a CAN frame (8 bytes)")
    return objects


def _mapping(s: Section, default: PdoMapping) -> PdoMapping:
    m = PdoMapping(number=s.integer("number", default=default.number, lo=1, hi=PDO_COUNT),
                   objects=_objects(s, default.objects))
    s.done()
    return m


def parse_pdo(drives: Section) -> PdoConfig:
    """The PDO settings of the ``drives`` section."""
    setup = drives.choice("pdo_setup", PdoSetup, "configure")
    s = drives.section("pdo", {})
    rpdo = _mapping(s.section("rpdo", {}), _DEFAULT.rpdo)
    if set(rpdo.objects) != set(RPDO_NEEDS):
        s.fail(s.key("rpdo.objects"), f"must be {' and '.join(m.name for m in RPDO_NEEDS)} (in either order), "
                                      f"got {', '.join(m.name for m in rpdo.objects)}")
    tpdo = _mapping(s.section("tpdo", {}), _DEFAULT.tpdo)
    missing = [m.name for m in TPDO_NEEDS if m not in tpdo.objects]
    if missing:
        s.fail(s.key("tpdo.objects"), f"must include {', '.join(missing)} (the loop reads them every cycle)")
    s.done()
    return PdoConfig(rpdo, tpdo, setup)
