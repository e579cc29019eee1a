"""``python -m kgdata``: the same as the ``kgdata`` console script.

The one module of the library that reaches up to the command line (:mod:`kgdata_cli`); nothing
imports it.
"""

from kgdata_cli.main import app

app(prog_name="kgdata")
