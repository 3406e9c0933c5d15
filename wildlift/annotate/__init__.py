"""WildLIFT-A's geometry core: box fitting, heading, keyframe interpolation, faces, ground."""
