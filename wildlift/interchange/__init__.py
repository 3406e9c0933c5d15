"""Tracks made elsewhere, brought in beside ours: pure parsers and matchers over typed arrays
with a thin shell that reads the views and appends one event (`cvat`)."""
