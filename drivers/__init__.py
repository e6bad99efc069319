"""The bus side: the CANopen / CiA 402 codec and object dictionary (shared with the emulator), unit conversions,
bus creation and budget, the two-drive master, drive/bus errors. Imports python-can and ``observer`` only."""
