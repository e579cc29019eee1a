"""Procedural category meshes, orientation templates, tabletop backgrounds and the samples."""
