"""Monte-Carlo sweeps: a scenario flown many times with its numbers drawn per run.

One module per concept (imported on use; nothing here is loaded with :mod:`derive`):

* :mod:`derive.sweep.spec`: sweep files (the base scenario, the runs, the seed, the sampling and what
  varies), their samples, and the batch of vehicles a chunk of runs flies as;
* :mod:`derive.sweep.metrics`: every run of a flight reduced to numbers: how it ended, the step
  responses of its referenced axes, its tilt, its battery, its trajectory downsampled;
* :mod:`derive.sweep.runner`: a whole sweep flown chunk by chunk as Dask tasks (a LocalCluster, or a
  running cluster), :func:`~derive.sweep.runner.run_sweep` returning its table as a DataFrame;
* :mod:`derive.sweep.store`: a sweep's results folder: its manifest (the content hash that decides
  whether a rerun resumes or is refused) and one Parquet part per finished chunk;
* :mod:`derive.sweep.report`: the success rate with its Wilson interval, histograms, each metric
  against each swept key, the trajectories' percentile bands, a text summary;
* ``derive/sweep/sweeps/``: the shipped sweeps (package data).

The command is ``quadcopter-derive sweep SWEEP --out DIR`` (:mod:`derive.cli`); docs/sweeps.md has
the whole of it.
"""
