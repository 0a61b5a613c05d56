"""One module per ``aog`` subcommand.

Each module defines ``HELP`` (one line), ``EXAMPLES`` (the end of its ``--help``),
``add_arguments(parser)`` and ``run(args) -> int``. Modules import heavy packages
(torch, matplotlib) inside ``run`` only, so that ``aog check`` starts fast.
"""
