"""Geometry: rigid transforms, the camera model, pose interpolation."""
