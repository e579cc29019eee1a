"""Running work units: batches with reports, resume, local processes (and Dask, later)."""
