"""``hil study``: many lockstep runs of the emulated rig on Dask — a grid of configuration values and Monte Carlo
samples — with their results streamed to disk and a report.

Modules along the way of a study: ``spec`` (the study YAML), ``cases`` (each case's configurations),
``inprocess`` (one case's lockstep run, the emulator in this process), ``worker`` (a case on a Dask worker:
certificate, run, row), ``runner`` (the cluster and the stream of rows), ``results`` (CSV, parquet, resume),
``report`` (report.md and its plots). Above ``hil.analysis`` and ``hil.run``; only ``hil.cli`` imports it.
"""
