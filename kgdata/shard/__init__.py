"""Training shards: per-instance samples of NOCS frames (crop, choose, observed points, NOCS,
pose, model points, graspness) with the category priors, in HDF5 (the schema:
:mod:`kgdata.io.shards`)."""
