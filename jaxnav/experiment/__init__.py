"""The experiment room: presets, run directories, metrics, checkpoints, Table 8 and figures.

Its modules, each one concern, importing only the world, the learner and the modules listed above them:

- ``host``: the cores this process may use; ``stats``: spread, Wilson intervals, the exact McNemar test
- ``config``: the config dataclass, presets, the command line, which fields a run's twins may differ in
- ``runs``: the runs axis (rewards x seeds) and its per-episode table; ``build``: config to env and trainer
- ``rundir``: a run directory's files, config.json, fingerprints, creating and resuming one
- ``metrics``: metrics.csv; ``locks``: who trains a directory now; ``summary``: summary.json, worker status
- ``restore``: checkpoints read back (any worker layout); ``extend``: --extend; ``tb_logger``: TensorBoard
- ``distributed``: a jax.distributed job's processes, their agreement, the merged files
- ``training``: the training of one process (or of one process's share); ``workers``: --workers' local job
- ``study``: the rewards and presets screened on the way to the remedy, which published screens name
- ``table8``: Table 8 (Eq. 17, 18); ``evaluation``: deterministic episodes of the runs and the controller
- ``planner_eval``: the planner settings eval.py takes (--planner) and their episodes
- ``results``: results.json's records; ``report``: table8.md; ``figures``: Figures 9-13 (matplotlib)
- ``derive``: runs that need no training; ``export``: policy files of runs and their card
- ``outputs``: a command's files moved into their folders together at the end, or none of them
- ``pipeline``: eval.py's whole pipeline; ``cli``: the command lines
"""
