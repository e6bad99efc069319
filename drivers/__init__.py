"""CANopen / CiA 402 codec, object dictionary, unit conversions, and the two-drive master over python-can."""
