"""Mirror Touch: visuo-tactile prediction for a tactile robot hand (MTNet/AMTNet)."""

__version__ = "0.1.0"
