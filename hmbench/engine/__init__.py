"""The engine: what a run, a training and a prediction do, from a ``plan.RunPlan`` to results on disk.

``plan`` (what to do), ``preflight`` (everything a plan names checked, and its datasets
opened, before anything is written), ``readers`` (which dataset reads a NAME or a PATH),
``runner`` (jobs of a run), ``fitting`` (learned estimators: fit or restore, ``hmbench
train``, ``--train-on``), ``seeds`` (``--seeds``: a job per seed), ``ensemble``
(``--ensemble``: the median of a job's seeds), ``train_tasks`` (trainings as executor
tasks), ``costs`` (the forecast), ``options`` (estimator options into keyword arguments,
checked against what each estimator declares), ``replay`` (a test split read once),
``evaluation`` (an estimator over a stream
of pairs), ``scoring`` (an evaluation as scores and rows), ``shards`` and ``executors``
(where the estimate step's tasks run), ``resume`` (``run --resume``), ``prediction``
(``hmbench predict``), ``environment`` (what a run's numbers depend on).

The engine writes through ``hmbench.results`` and knows no command line.
"""
