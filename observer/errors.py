"""The root of the project's exception tree, and the errors of the mathematics.

``observer`` is the bottom of the import graph, so the root lives here; every other package defines its own
errors next to the code that raises them (``drivers.errors``, ``hil.log.errors``, ``sim_plant.plant``) under
:class:`HilError`. Each error also inherits the matching built-in, as python-can does
(``CanTimeoutError(CanError, TimeoutError)``), so callers that only know the built-ins still catch them.
The CLI maps them to exit codes (``hil.cli.exitcodes``).
"""

from __future__ import annotations


class HilError(Exception):
    """Root of every error this project raises on purpose."""


class ConfigError(HilError, ValueError):
    """A configuration value, parameter or command-line value is invalid (bad input)."""


class ObserverDesignError(HilError, ArithmeticError):
    """An LMI design is infeasible, or its answer failed the float64 certificate."""
