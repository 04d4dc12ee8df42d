"""The reporting layer: a run's files on disk, its scores, leaderboards, figures and comparisons.

- ``store``: run.json and predictions.csv (``JobResult``, ``RunWriter``, ``load``, ``Run``);
  its public names are re-exported here, so ``hmbench.results.load(run_dir)`` reads a run;
  ``integrity``: a run folder checked against what its run.json records (``DamagedRun``).
- ``metrics``: per-bin error, weighted mean error, MAE, bootstrap intervals; ``paired``:
  paired comparisons of two estimators on the same pairs; ``seeds``: a run of several seeds.
- ``board``: a leaderboard as data (``cells``: its cells' text), rendered by ``leaderboard``
  (Markdown), ``terminal`` and ``exports``; ``figures``: PNG figures of runs;
  ``compare``: two runs side by side; ``predict_figure``: ``hmbench predict --plot``.

Nothing here runs an estimator: this layer reads what the engine (``hmbench.engine``) wrote.
"""

from hmbench.files import atomic_write_bytes, atomic_write_json, atomic_write_text, json_safe
from hmbench.results.integrity import DamagedRun
from hmbench.results.store import (
                                   CSV_COLUMNS,
                                   FINAL_STATUSES,
                                   JOB_STATUSES,
                                   OMEGA_COLUMNS,
                                   PREDICTION_COLUMNS,
                                   PREDICTIONS_FILE,
                                   RUN_FILE,
                                   SCHEMA_VERSION,
                                   JobResult,
                                   Run,
                                   RunWriter,
                                   load,
                                   read_meta,
)

__all__ = ["CSV_COLUMNS", "FINAL_STATUSES", "JOB_STATUSES", "OMEGA_COLUMNS", "PREDICTION_COLUMNS", "PREDICTIONS_FILE",
           "RUN_FILE", "SCHEMA_VERSION", "DamagedRun", "JobResult", "Run", "RunWriter", "atomic_write_bytes",
           "atomic_write_json", "atomic_write_text", "json_safe", "load", "read_meta"]
