"""After a run: replay of a log, scoring against the encoder and the truth, the summary, reports and plots.

Imports ``hil.run`` (the same estimation pipeline, bit-identical), ``hil.log``, ``hil.config``, ``drivers``, ``observer``.
"""
