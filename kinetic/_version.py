"""The package version, in a module of its own so that any module can import it without
importing the package (``kinetic/__init__.py`` re-exports it as ``kinetic.__version__``)."""

__version__ = "0.1.0"
