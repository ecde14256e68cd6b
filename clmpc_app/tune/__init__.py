"""Multi-objective tuning of a preset under constraints: ``clmpc tune`` (docs/tuning.md).

=================  ===============================================================
module             job
=================  ===============================================================
:mod:`.spec`       the tune file: parse, validate against the spec, normalize, hash
:mod:`.metrics`    metric expressions (``rms_cmd_post``, ``switch_times[0]``, ``count(…)``)
:mod:`.objectives` objectives, aggregates (mean, worst, CVaR), constraints
:mod:`.folder`     the tune folder: manifest, lock, ``study.db``
:mod:`.study`      the Optuna study (SQLite), its sampler and search space
:mod:`.trials`     a trial's runs → its values, constraints and mean metrics
:mod:`.engine`     ask-and-tell in generations through the sweep backends; resume
:mod:`.pareto`     Pareto front, hypervolume
:mod:`.results`    the study's trials read back and classified
:mod:`.validate`   the Pareto points on the held-out set, and their presets' runs
:mod:`.figures`    Pareto front and hypervolume history (PNG + SVG)
:mod:`.report`     ``trials.parquet``, ``pareto/NN.toml``, ``index.html``
:mod:`.finish`     the end of a tune: validation and every output
:mod:`.progress`   the progress bar
=================  ===============================================================

Importing this package imports Optuna (about a second): the ``clmpc`` command imports it
only for ``clmpc tune``.
"""
