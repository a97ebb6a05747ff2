"""Models: MTNet (and, later, AMTNet)."""

from mtnet.models.mtnet import Gaussian, MTNet, MTNetConfig, MTNetOutput

__all__ = ["Gaussian", "MTNet", "MTNetConfig", "MTNetOutput"]
