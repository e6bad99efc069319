"""The emulated two-drive rig: stiff plant integrator, CiA 402 drive nodes, modes, faults, truth log."""

from sim_plant.plant import Plant, Tolerance

__all__ = ["Plant", "Tolerance"]
