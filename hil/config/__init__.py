"""The configuration: YAML loading and validation into frozen dataclasses (SI units), and the fault-spec grammar.

Imports ``drivers`` and ``observer`` only (no other ``hil`` package): the emulator shares it with the service.
"""

from hil.config.loader import INTERFACES, load_config, parse_config, parse_split, with_bus, with_overrides
from hil.config.model import (
    OBSERVER_NAMES,
    AccelFilter,
    Config,
    ControllerConfig,
    CpuPin,
    EmulatorConfig,
    EmulatorCpu,
    EmulatorMode,
    EncoderConfig,
    LinkConfig,
    LogConfig,
    LoopConfig,
    ObserverConfig,
    SafetyConfig,
    TrajectoryConfig,
    TrajectoryKind,
    WaitStrategy,
)

__all__ = [
    "INTERFACES",
    "OBSERVER_NAMES",
    "AccelFilter",
    "Config",
    "ControllerConfig",
    "CpuPin",
    "EmulatorConfig",
    "EmulatorCpu",
    "EmulatorMode",
    "EncoderConfig",
    "LinkConfig",
    "LogConfig",
    "LoopConfig",
    "ObserverConfig",
    "SafetyConfig",
    "TrajectoryConfig",
    "TrajectoryKind",
    "WaitStrategy",
    "load_config",
    "parse_config",
    "parse_split",
    "with_bus",
    "with_overrides",
]
