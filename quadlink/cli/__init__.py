"""The ``quadlink`` command line: the composition root (DESIGN.md s2).

- ``main``: the parser of every subcommand and the one-line errors
- ``commands``: ``sim``, ``check``, ``fly`` and ``replay``
- ``companion``: ``quadlink companion``'s options and loop
- ``exits``: the exit statuses
"""

from .main import build_parser, main

__all__ = ["build_parser", "main"]
