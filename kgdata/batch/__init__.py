"""Running work units: one unit's result (``units``), a batch of them with its report
(``runner``), and the executors that run them in this process, in local processes or on a
Dask cluster (``executors``). Every stage runs its units through here."""
