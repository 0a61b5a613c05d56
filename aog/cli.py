"""The ``aog`` command: builds the subcommands and maps every failure to an exit code."""

from __future__ import annotations

import argparse
import contextlib
import enum
import errno
import importlib
import os
import sys
import warnings

from taskgraph.atomic import staged

__all__ = ["main", "ExitCode", "COMMANDS"]


class ExitCode(enum.IntEnum):
    OK = 0
    FAILURE = 1  # a runtime failure, e.g. an adaptor that diverged
    INVALID = 2  # invalid input or usage: a parse error, a bad file, a bad config
    INTERRUPTED = 130
    PIPE_CLOSED = 141  # the output pipe closed early (128 + SIGPIPE, as a shell reports it): outcome unknown


_MACHINE_ERRORS = {errno.ENOSPC, errno.EDQUOT, errno.EIO}

#: Subcommand name -> module in aog.commands, in the order ``aog --help`` lists them.
COMMANDS = {
    "check": "check",
    "query": "query",
    "draw": "draw",
    "record": "record", "demos": "demos",
    "train": "train", "evaluate": "evaluate", "reproduce": "reproduce",
    "bench": "bench",
    "progress": "progress",
    "demo": "demo",
}


def _version() -> str:
    from predictor.io import software_versions

    versions = software_versions()
    return f"aog (aog-hrc {versions['aog-hrc']}, torch {versions['torch']}, Python {sys.version.split()[0]})"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="aog",
        description="Human intention and trajectory prediction for human-robot collaboration, "
        "constrained by an AND-OR task graph (.aog) and adapted online to each person.",
        epilog="examples:\n  aog check tasks/card_making.aog\n  aog query tasks/card_making.aog --done take_card\n"
        "  aog draw tasks/card_making.aog -o card.png\n\nRun 'aog COMMAND --help' for each command's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--traceback", action="store_true", help="show the full traceback of an error")
    parser.add_argument("--version", action="version", version=_version(),
                        help="show the versions of aog-hrc and torch, and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(f"aog.commands.{module_name}")
        cmd = sub.add_parser(
            name,
            help=module.HELP,
            description=getattr(module, "DESCRIPTION", module.HELP),
            epilog="examples:\n" + "\n".join(f"  {line}" for line in module.EXAMPLES),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        cmd.add_argument("--traceback", action="store_true", default=argparse.SUPPRESS,
                         help="show the full traceback of an error")
        module.add_arguments(cmd)
        cmd.set_defaults(_run=module.run, _staged=getattr(module, "STAGED", False))
    return parser


def _printable(text) -> str:
    from taskgraph.errors import printable  # a message may quote a file's bytes: never echo a control byte

    return printable(str(text))


def _one_line(message, category, filename, lineno, file=None, line=None) -> None:
    print(_printable(f"aog: warning: {message}"), file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings():  # a library's warning, as one line of the command's output
            warnings.showwarning = _one_line
            with staged() if args._staged else contextlib.nullcontext():  # all the outputs, or none
                return int(args._run(args) or ExitCode.OK)
    except KeyboardInterrupt:
        print("aog: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED
    except BrokenPipeError:  # under `| head`: what was not printed may have been an error, so not OK
        devnull = os.open(os.devnull, os.O_WRONLY)
        for stream in (sys.stdout, sys.stderr):  # quiet exit: the interpreter's last flush has nowhere to fail
            os.dup2(devnull, stream.fileno())
        return ExitCode.PIPE_CLOSED
    except Exception as exc:
        if args.traceback:
            raise
        code = getattr(exc, "exit_code", None)
        if code is not None:  # the packages' own errors carry their exit code and a full message
            print(_printable(exc), file=sys.stderr)
            return code
        if isinstance(exc, OSError):
            where = f"{exc.filename}: " if exc.filename else ""
            print(_printable(f"{where}error: {exc.strerror or exc}"), file=sys.stderr)
            # a full disk or a failing device is the machine's trouble, not the input's
            return ExitCode.FAILURE if exc.errno in _MACHINE_ERRORS else ExitCode.INVALID
        print(_printable(f"aog: internal error: {type(exc).__name__}: {exc}\n(rerun with --traceback and report it)"),
              file=sys.stderr)
        return ExitCode.FAILURE
