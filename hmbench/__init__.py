"""hmbench: a benchmark harness for estimating head motion from egocentric video.

The public API a plugin author needs: ``hookimpl``, ``Estimator``, ``Dataset``, ``Pair``,
``Camera`` (and ``Protocol``, ``HmbenchError``). For notebooks: ``hmbench.predict`` and
``hmbench.run`` (``hmbench.api``), imported on first use so that ``import hmbench`` stays light.
"""

from typing import Any


from hmbench.dataset import Dataset
from hmbench.errors import HmbenchError
from hmbench.estimator import Estimator, PaperResult
from hmbench.hookspecs import hookimpl
from hmbench.pair import Camera, Pair
from hmbench.protocol import Protocol

__version__ = "0.1.0"
__all__ = ["Camera", "Dataset", "Estimator", "HmbenchError", "Pair", "PaperResult", "Protocol", "hookimpl",
           "predict", "run", "__version__"]


def __getattr__(name: str) -> Any:
    if name in ("predict", "run"):  # the API pulls in the command line and pandas: only when used
        from hmbench import api

        return getattr(api, name)
    raise AttributeError(f"module 'hmbench' has no attribute {name!r}")
