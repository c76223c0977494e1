"""calib's study server: serves the stimuli, runs the participant flow, records answers."""

__version__ = "0.1.0"
