"""How an emulated drive departs from what the master would find easiest, per :class:`drivers.od.DriveProfile`.

``CIA402_DEFAULT`` plays an off-the-shelf drive: the delays are of the order real drives show (a few ms for the
power stage to enable, a mode switch taking effect some ms after 0x6060 is written).

What it does: the factory PDOs and no 0x608F of :func:`drivers.od.build_dictionary`; no boot-up when the emulator
starts (it was powered long before; an NMT reset makes it announce itself); expedited SDO answers without the size
indicated; 0x6061 follows 0x6060 only ``mode_delay`` later and the enabling transitions (2, 3, 4, 16) take effect
``transition_delay`` after the controlword (disabling ones, quick stop and fault reset at once); entering
*operation enabled* in CST while 0x1006 is 0 faults with EMCY 0x6320; statusword bits 8 (torque non-zero), 14 and
15 (a SYNC counter) change while running.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.od import DriveProfile


@dataclass(frozen=True, slots=True)
class Quirks:
    """How an emulated drive departs from what the master would find easiest (see the module docstring)."""

    announce_power_on: bool = True  # boot-up message when the emulator starts
    indicate_size: bool = True  # expedited SDO upload answers indicate their size
    mode_delay_ns: int = 0  # 0x6061 follows 0x6060 after this long
    transition_delay_ns: int = 0  # enabling CiA 402 transitions take this long
    needs_cycle_period: bool = False  # CST refuses to enable (fault, EMCY 0x6320) while 0x1006 = 0
    manufacturer_bits: bool = False  # statusword bits 8, 14, 15 change while running


QUIRKS = {
    DriveProfile.PROJECT: Quirks(),
    DriveProfile.CIA402_DEFAULT: Quirks(announce_power_on=False, indicate_size=False, mode_delay_ns=8_000_000,
                                        transition_delay_ns=4_000_000, needs_cycle_period=True,
                                        manufacturer_bits=True),
}
