"""One run: session, deadline loop, estimation pipeline and acceleration, controller, trajectories, safety, signals.

Imports ``hil.config``, ``hil.log``, ``hil.timing``, ``drivers``, ``observer``; starts (never imports) ``sim_plant``.
"""
