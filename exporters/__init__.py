"""Dataset exporters (KITTI, Omni3D, catalogs, CSV, MOTChallenge, Rerun).

They read views, never the raw log, and write deterministic output. The formats arrive
with the exporters issue; the log itself is exported by ``store`` (``export-parquet``).
"""
