"""One module per ``aog`` subcommand.

Each module defines ``HELP`` (one line), ``EXAMPLES`` (the end of its ``--help``),
``add_arguments(parser)`` and ``run(args) -> int``. Modules import heavy packages
(torch, matplotlib) inside ``run`` only, so that ``aog check`` starts fast. Argument types that
several commands share are defined here.
"""

import argparse


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1 (a count of episodes, epochs, frames)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer; got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer; got {value}")
    return value
