"""Why a run ended (:class:`StopReason`): apart from the loop, so that the exit-code policy and the docs read it
without importing the loop and all it needs."""

from __future__ import annotations

import enum


class StopReason(enum.IntEnum):
    """Why the loop ended; anything but COMPLETED is a safe stop."""

    COMPLETED = 0  # the whole duration ran (then zero torque, drives disabled, NMT stop)
    SIGINT = 1  # Ctrl-C
    SIGTERM = 2  # a termination request
    DRIVE_FAULT = 3  # an EMCY, or a drive left operation enabled (its CiA 402 state named)
    TPDO_LOST = 4  # an axis (or the accelerometer) without a fresh TPDO for longer than safety.tpdo_holdover
    FOLLOWING_ERROR = 5  # the motor left the reference by more than safety.following_error
    BUS_ERROR = 6  # python-can raised
    LOG_ERROR = 7  # the log could not be written
    DRIVE_LOST = 8  # a drive's heartbeat stopped (or the emulator process died)
    DISK_FULL = 9  # the log's filesystem fell below log.min_free: stopped while the log can still be finished
    ENVELOPE = 10  # an identification experiment left its motion window or reached its torque limit
    DRIVE_RESET = 11  # a drive rebooted (boot-up message) or its heartbeat left NMT operational
    BUS_OFF = 12  # the CAN controller reported bus-off (an error frame)
    TX_QUEUE_FULL = 13  # the transmit queue (ENOBUFS) held back a SYNC or RPDO for safety.tx_full_cycles cycles
