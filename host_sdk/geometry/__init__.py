"""Geometry: camera models, calibration, triangulation. Pure functions over numpy arrays, SI units."""
