"""Plain-int object-dictionary keys an emulated drive touches at every SYNC, and the EMCY error register."""

from __future__ import annotations

from drivers.codec import ErrorRegister
from drivers.od import Obj
from sim_plant.pdo import PDO_INDICES

# Plain-int dictionary keys of the objects touched at every SYNC (an int hashes faster than an IntEnum member).
K_STATUSWORD = (int(Obj.STATUSWORD), 0)
K_CONTROLWORD = (int(Obj.CONTROLWORD), 0)
K_MODE = (int(Obj.MODES_OF_OPERATION), 0)
K_MODE_DISPLAY = (int(Obj.MODES_DISPLAY), 0)
K_POSITION = (int(Obj.POSITION_ACTUAL), 0)
K_VELOCITY = (int(Obj.VELOCITY_ACTUAL), 0)
K_TARGET = (int(Obj.TARGET_TORQUE), 0)
K_MAX_TORQUE = (int(Obj.MAX_TORQUE), 0)
K_TORQUE = (int(Obj.TORQUE_ACTUAL), 0)
K_CYCLE_PERIOD = (int(Obj.CYCLE_PERIOD), 0)
COB_KEYS = frozenset((i, 1) for i in PDO_INDICES if i & 0x200 == 0)  # 0x14xx/0x18xx :01, + node ID


def error_register_for(code: int) -> int:
    """Error register 0x1001 for an EMCY code: generic bit plus the class bit of the code's first digit."""
    classes = {0x2: ErrorRegister.CURRENT, 0x3: ErrorRegister.VOLTAGE, 0x4: ErrorRegister.TEMPERATURE,
               0x8: ErrorRegister.COMMUNICATION}
    return int(ErrorRegister.GENERIC | classes.get(code >> 12, ErrorRegister.GENERIC))
