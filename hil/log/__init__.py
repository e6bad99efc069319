"""The log kit: record wire format, pipe, writer processes, column blocks, every topic and schema, the readers.

Shared by the service and the emulator's truth log; imports ``hil.config``, ``hil.timing``, ``drivers``, ``observer``.
"""
