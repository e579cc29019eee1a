"""Exports of a kgdata run into the field's released layouts (``kgdata export nocs|graspnet``)."""
