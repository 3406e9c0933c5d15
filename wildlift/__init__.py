"""WildLIFT: drone wildlife video lifted to 3D tracks, boxes and viewpoint coverage."""

__version__ = "0.1.0"
