"""Dataset exporters (KITTI, Omni3D, catalogs, CSV, MOTChallenge) and the Rerun replay.

They read views through `exporters.source`, never the raw log, and write deterministic
output. Their commands plug into ``wildlift`` by entry point (``exporters.commands``).
"""
