"""Vision: the board from camera images alone (calibration, per-square reading, move inference)."""
