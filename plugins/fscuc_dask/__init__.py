"""The ``dask`` executor: runs a study's units of work on a Dask cluster (or a local one)."""
