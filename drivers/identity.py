"""Who a drive is: device type 0x1000, identity 0x1018 (vendor, product, revision, serial) and the manufacturer's
names 0x1008 / 0x1009 / 0x100A (strings, usually longer than 4 bytes: segmented SDO).

Read at bring-up (into the MCAP metadata, the run summary and ``/hil/events``), before the confirmation of
``hil run`` on a real rig, and by ``hil doctor``. Only 0x1000 and 0x1018:01 are mandatory in CiA 301; whatever
else a drive lacks reads as ``None``.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.errors import DriveError
from drivers.od import PRODUCT_CODE, U8, U32, VENDOR_ID, EmulatorClock, Obj
from drivers.sdo_client import SdoClient

CIA402_PROFILE = 0x0192  # device type bits 0–15: the device profile number


@dataclass(frozen=True, slots=True)
class DriveIdentity:
    node: int
    device_type: int | None
    vendor_id: int | None
    product_code: int | None
    revision: int | None
    serial: int | None
    name: str | None
    hardware: str | None
    software: str | None

    @property
    def is_cia402(self) -> bool:
        return self.device_type is not None and self.device_type & 0xFFFF == CIA402_PROFILE

    def describe(self) -> str:
        """One line: 'node 1: "name" vendor 0x… product 0x… rev 0x… serial … hw "…" sw "…"'."""
        def num(v: int | None) -> str:
            return "?" if v is None else f"0x{v:08X}"

        def txt(v: str | None) -> str:
            return "?" if v is None else f'"{v}"'

        return (f"node {self.node}: {txt(self.name)} vendor {num(self.vendor_id)} product {num(self.product_code)} "
                f"revision {num(self.revision)} serial {num(self.serial)} hardware {txt(self.hardware)} "
                f"software {txt(self.software)} device type {num(self.device_type)}")

    def as_record(self) -> dict[str, str]:
        """The identity as an MCAP metadata record (str → str; absent objects as '')."""
        def num(v: int | None) -> str:
            return "" if v is None else f"0x{v:08X}"

        return {"node": str(self.node), "device_type": num(self.device_type), "vendor_id": num(self.vendor_id),
                "product_code": num(self.product_code), "revision": num(self.revision), "serial": num(self.serial),
                "name": self.name or "", "hardware": self.hardware or "", "software": self.software or ""}


def read_identity(sdo: SdoClient) -> DriveIdentity:
    """Every identity object of one drive (SDO uploads only)."""
    device_type = sdo.read_optional(Obj.DEVICE_TYPE, 0, U32)
    vendor, product, revision, serial = (sdo.read_optional(Obj.IDENTITY, i, U32) for i in range(1, 5))
    return DriveIdentity(sdo.node, device_type, vendor, product, revision, serial,
                         sdo.read_text(Obj.DEVICE_NAME, 0), sdo.read_text(Obj.HARDWARE_VERSION, 0),
                         sdo.read_text(Obj.SOFTWARE_VERSION, 0))


def emulator_clock(sdo: SdoClient, identity: DriveIdentity) -> EmulatorClock:
    """How the far end keeps time: 0x2F00, read only from a node whose identity is the emulator's (vendor
    :data:`drivers.od.VENDOR_ID`, product :data:`drivers.od.PRODUCT_CODE`); ``UNKNOWN`` for every other drive."""
    if identity.vendor_id != VENDOR_ID or identity.product_code != PRODUCT_CODE:
        return EmulatorClock.UNKNOWN
    value = sdo.read_optional(Obj.EMULATOR_CLOCK, 0, U8)
    try:
        return EmulatorClock(value or 0)
    except ValueError:
        return EmulatorClock.UNKNOWN


def check_cia402(identity: DriveIdentity) -> None:
    """A node that is not a CiA 402 drive (a wrong node ID, most likely) must not be driven."""
    if not identity.is_cia402:
        seen = "absent" if identity.device_type is None else f"0x{identity.device_type:08X}"
        raise DriveError(f"node {identity.node}: device type 0x1000 is {seen}, not a CiA 402 drive "
                         f"(profile 0x{CIA402_PROFILE:04X} in bits 0-15); check drives.*.node_id")
