"""Pose estimation from face landmarks, depth and carrier geometry, and its validity checks."""
