"""The HIL service: configuration, the deadline loop, safety, MCAP logging, replay, and the ``hil`` CLI."""
