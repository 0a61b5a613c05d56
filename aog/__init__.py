"""The ``aog`` command line: one command, one subcommand per job (see ``aog --help``)."""
