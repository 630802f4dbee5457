"""Running fireevac's work on Ray: one machine by default, a cluster by one flag.

- :mod:`fireevac.distributed.cluster`: joining or starting Ray (:func:`~fireevac.distributed.cluster.ray_session`)
  and running named tasks on it with retries, progress and per-task errors
  (:func:`~fireevac.distributed.cluster.run_tasks`); ``fireevac reproduce --ray`` uses it for its cells.
- :mod:`fireevac.distributed.sweep`: ``fireevac sweep SWEEP.yaml``, grids of training runs and
  evaluation cells, merged into one CSV and a Markdown table, resumable.

Ray is an optional extra (``pip install -e ".[ray]"``); nothing here imports it until it is used.
The distributed collection of training (``--set collector=ray``) lives with the trainer, in
:mod:`fireevac.train.ray_collect`.  Recipes and measured figures: ``docs/scaling.md``.
"""
