"""WildLIFT: drone wildlife video lifted to 3D tracks, boxes and viewpoint coverage."""

import os

# FFmpeg's own warnings about a damaged video would print lines beside our one-line error
# (which says the same, naming the file); the user's own setting wins.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

__version__ = "0.1.0"
