"""physmotion: physically plausible human motion from video (Xie et al., ICCV 2021, rebuilt)."""

__version__ = "0.1.0"
