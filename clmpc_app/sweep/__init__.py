"""Sweeps and Monte Carlo studies: ``clmpc sweep`` (docs/sweeps.md).

=================  ===============================================================
module             job
=================  ===============================================================
:mod:`.spec`       the sweep file: parse, validate, normalize, hash
:mod:`.expand`     grid × samples with seeded draws → one :class:`RunSpec` per run
:mod:`.worker`     what a worker runs: a batch of runs → results rows
:mod:`.backends`   local worker processes, or a Dask cluster (``distributed``)
:mod:`.engine`     batching, retries after a dead worker, signals, resume
:mod:`.store`      the sweep folder: manifest, part files, ``results.parquet``
:mod:`.progress`   the progress bar
:mod:`.summary`    tables per swept key, figures, ``summary/index.html``
:mod:`.cli`        ``clmpc sweep``, ``clmpc sweep summary``, ``--from-sweep``
=================  ===============================================================
"""

from .expand import RunSpec, expand, params_of, run_spec
from .spec import Sweep, SweepError, load, parse

__all__ = ["RunSpec", "Sweep", "SweepError", "expand", "load", "params_of", "parse", "run_spec"]
