"""``python -m kgdata_cli``: the same as the ``kgdata`` console script."""

from kgdata_cli.main import app

app(prog_name="kgdata")
