"""AssistLab: psychophysics experiments on power-assist robots."""

__version__ = "0.1.0"
