"""The ``flexarm`` command line (installed as the ``flexarm`` console script): ``main`` and the parser it runs."""

from .main import build_parser, main

__all__ = ["build_parser", "main"]
