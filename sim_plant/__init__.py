"""The emulated rig: stiff plant integrator, CiA 402 drive nodes, fault injection, the ``sim-plant`` command.

Imports ``drivers``, ``observer``, and of ``hil`` only ``hil.config``, ``hil.log`` and ``hil.timing``."""

from sim_plant.plant import Plant, Tolerance

__all__ = ["Plant", "Tolerance"]
