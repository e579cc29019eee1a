"""Mesh loading, repair, units, canonical orientation, NOCS normalisation and point sampling."""
