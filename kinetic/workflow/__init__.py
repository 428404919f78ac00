"""The workflow around the science library: configs, runs, sweeps and executors.

Nothing here computes physics; it reads TOML configs (:mod:`.config`), runs studies into
output folders with resumable tasks and metadata (:mod:`.runs`), spreads parameter sweeps over
local threads or a Dask cluster (:mod:`.sweep`, :mod:`.executors`) and is driven by the
``kinetic`` command line (:mod:`kinetic.cli`, which imports it and the built-in studies).
"""
