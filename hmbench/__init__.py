"""hmbench: a benchmark harness for estimating head motion from egocentric video.

The public API a plugin author needs: ``hookimpl``, ``Estimator``, ``Dataset``, ``Pair``,
``Camera`` (and ``Protocol``, ``HmbenchError``).
"""

from hmbench.dataset import Dataset
from hmbench.errors import HmbenchError
from hmbench.estimator import Estimator, PaperResult
from hmbench.hookspecs import hookimpl
from hmbench.pair import Camera, Pair
from hmbench.protocol import Protocol

__version__ = "0.1.0"
__all__ = ["Camera", "Dataset", "Estimator", "HmbenchError", "Pair", "PaperResult", "Protocol", "hookimpl",
           "__version__"]
