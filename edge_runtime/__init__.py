"""The coldpick edge runtime: one process from stereo frame to serial command. Never imports torch."""

__version__ = "0.1.0"
