"""The ``hil`` command: one module per command, argument parsing and the exit-code policy (only here).

Imports any other ``hil`` package; nothing imports it.
"""
