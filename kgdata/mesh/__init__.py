"""Meshes in memory: loading, repair, units, canonical orientation, appearance, point
sampling, distance fields and triangle grids (the normalize stage is :mod:`kgdata.normalize`)."""
