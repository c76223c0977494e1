"""The analysis: observations, measures, figures, human model, simulated participants, power."""
