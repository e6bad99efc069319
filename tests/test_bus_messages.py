"""A bus that cannot be opened is named as a user types it: ``'socketcan'``, not the enum's repr."""

from __future__ import annotations

import pytest

from drivers.bus import open_bus
from drivers.errors import BusError
from drivers.settings import BusConfig, BusInterface


def test_a_missing_socketcan_channel_is_named_as_typed() -> None:
    with pytest.raises(BusError) as exc:
        open_bus(BusConfig(BusInterface.SOCKETCAN, "nonexist0", 1e6, 0))
    msg = str(exc.value)
    assert msg.startswith("cannot open CAN interface 'socketcan' channel 'nonexist0': "), msg
    assert "BusInterface" not in msg and "\n" not in msg
