"""Figures drawn from a study's CSV files alone (installed as kinetic.analysis).

One module per study, each with ``plot(outdir) -> list[Path]`` writing PNG and PDF.  Plot
helpers take a matplotlib ``Axes`` and return it.  Only this subpackage imports pyplot.
"""
