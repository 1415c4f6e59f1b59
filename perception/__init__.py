"""Detectors, datasets, confidence manifolds and navigation networks."""
