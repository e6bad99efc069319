"""``hil identify``: the rig's parameters from its own motion — the experiments, the fits, the report."""
