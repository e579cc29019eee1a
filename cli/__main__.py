"""``python -m cli``: the same as the ``kgdata`` console script."""

from cli.main import app

app(prog_name="kgdata")
