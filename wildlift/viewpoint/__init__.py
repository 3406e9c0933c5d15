"""WildLIFT-V: viewpoint visibility, quality, occlusion and coverage."""
