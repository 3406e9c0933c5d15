"""Reconstruction and segmentation backends: precomputed folders, the simulator's
emulators, and the real models loaded from local paths."""
