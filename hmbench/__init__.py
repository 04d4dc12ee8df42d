"""hmbench: a benchmark harness for estimating head motion from egocentric video.

The public API a plugin author needs: ``hookimpl``, ``Estimator``, ``Dataset``, ``Pair``,
``Camera`` (and ``Protocol``, ``HmbenchError``, ``EstimatorOption``). For notebooks: ``hmbench.predict`` and
``hmbench.run`` (``hmbench.api``), imported on first use so that ``import hmbench`` stays light.

The package's layers are folders: the modules directly in ``hmbench/`` are the contract and
the toolkit a plugin may import; ``hmbench.engine`` runs plans, ``hmbench.results`` reads,
scores and reports what runs wrote, ``hmbench.cli`` is the command line. Modules that lived
directly in ``hmbench/`` before that split (``hmbench.runner``, ``hmbench.leaderboard``, ...)
still import under their old names, with a ``DeprecationWarning`` (``MOVED``).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings
from collections.abc import Sequence
from typing import Any

from hmbench.dataset import Dataset
from hmbench.errors import HmbenchError
from hmbench.estimator import Estimator, PaperResult
from hmbench.hookspecs import hookimpl
from hmbench.option_schema import EstimatorOption
from hmbench.pair import Camera, Pair
from hmbench.protocol import Protocol

__version__ = "0.1.0"
__all__ = ["Camera", "Dataset", "Estimator", "EstimatorOption", "HmbenchError", "Pair", "PaperResult", "Protocol",
           "hookimpl", "predict", "run", "__version__"]

#: Old module name -> where it lives now. The old name gives the same module object.
MOVED = {
    **{f"hmbench.{m}": f"hmbench.engine.{m}" for m in (
        "runner", "fitting", "options", "replay", "evaluation", "shards", "executors", "resume", "prediction",
        "environment")},
    **{f"hmbench.{m}": f"hmbench.results.{m}" for m in (
        "metrics", "leaderboard", "figures", "compare", "predict_figure")},
    "hmbench.cli_output": "hmbench.cli.output",
    "hmbench.cli_results": "hmbench.cli.report",
    "hmbench.cli_cache": "hmbench.cli.cache",
    "hmbench.cli_predict": "hmbench.cli.predict",
}


class _MovedModuleLoader(importlib.abc.Loader):
    """Imports a moved module under its new name and hands that same module object to the old one."""

    def __init__(self, new_name: str):
        self.new_name = new_name

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        warnings.warn(f"{spec.name} moved to {self.new_name}; import it from there", DeprecationWarning,
                      stacklevel=4)
        return importlib.import_module(self.new_name)

    def exec_module(self, module: types.ModuleType) -> None:
        """Nothing to run: the module was executed under its new name."""


class _MovedModuleFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path: Sequence[str] | None,
                  target: types.ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED:
            return None
        return importlib.machinery.ModuleSpec(fullname, _MovedModuleLoader(MOVED[fullname]))


if not any(isinstance(finder, _MovedModuleFinder) for finder in sys.meta_path):
    sys.meta_path.append(_MovedModuleFinder())


def __getattr__(name: str) -> Any:
    if name in ("predict", "run"):  # the API pulls in the command line and pandas: only when used
        from hmbench import api

        return getattr(api, name)
    if f"hmbench.{name}" in MOVED:  # ``import hmbench; hmbench.runner``, as before the move
        return importlib.import_module(f"hmbench.{name}")
    raise AttributeError(f"module 'hmbench' has no attribute {name!r}")
