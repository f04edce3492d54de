"""The experiment room: presets, run directories, metrics, checkpoints, Table 8 and figures."""
