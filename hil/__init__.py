"""The HIL service along its data path: ``config`` → ``log`` → ``run`` (loop, estimation) → ``analysis`` → ``cli``.

May import ``drivers`` and ``observer``; ``sim_plant`` only where the emulator is started (``hil.run.emulate``).
"""
