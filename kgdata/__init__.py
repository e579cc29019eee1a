"""kgdata: training data and prior knowledge for category-level 6D pose and graspability.

The library computes; the ``kgdata`` command line (package ``cli``) only parses arguments and
shows progress. See README.md for the pipeline and ARCHITECTURE.md for the design.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("kgdata")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

from kgdata.compiled import configure_cache  # noqa: E402
from kgdata.errors import InputError, KgdataError  # noqa: E402

configure_cache()  # before any kernel module imports numba

__all__ = ["InputError", "KgdataError", "__version__"]
