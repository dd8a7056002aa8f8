"""``companion replay``: recorded flights through the flight service again, or into the plant
(docs/replay.md). Nothing here imports ``hil``; the plant runs as a separate process."""
