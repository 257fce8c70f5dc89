"""``sketchfit batch``: many sessions replayed on Dask, from a laptop to a render farm (FORMATS.md section 4).

- :mod:`~sketchfit.batch.manifest`: the manifest, checked before any work.
- :mod:`~sketchfit.batch.inputs`: a run's inputs on its worker (URLs through fsspec, content hashes).
- :mod:`~sketchfit.batch.worker`: one run as a task: ``sketchfit fit`` itself, then its record.
- :mod:`~sketchfit.batch.runner`: the cluster, retries, the progress bar and ``batch.json``.
- :mod:`~sketchfit.batch.cli`: the command.

Dask is imported only when a batch runs.  The plan for one cloud larger than a machine is in
``docs/design/distributed.md``.
"""
