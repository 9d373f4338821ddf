"""Geometry every stage shares: poses that know their convention, calibrated cameras, lens models and rotations
(numpy, with torch twins tested against them)."""
