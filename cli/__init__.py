"""The ``kgdata`` command line: a thin typer layer over the :mod:`kgdata` library."""
