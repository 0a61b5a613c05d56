"""One module per ``aog`` subcommand.

Each module defines ``HELP`` (one line), ``EXAMPLES`` (the end of its ``--help``),
``add_arguments(parser)`` and ``run(args) -> int``. Modules import heavy packages
(torch, matplotlib) inside ``run`` only, so that ``aog check`` starts fast. Argument types that
several commands share are defined here.
"""

import argparse
import math
import os

from predictor.config import MAX_SEED, usable_cpus  # light: no torch


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1 (a count of episodes, epochs, frames)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer; got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer; got {value}")
    return value


def non_negative_int(text: str) -> int:
    """argparse type: a whole number in 0..MAX_SEED (a seed)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0; got {text!r}")
    if value > MAX_SEED:
        raise argparse.ArgumentTypeError(f"expected an integer in 0..{MAX_SEED} (2**63 - 1); got {text!r}")
    return value


def has_control(text: str) -> bool:
    """Whether ``text`` holds a C0 or C1 control character (an escape, a newline, DEL)."""
    return any(ord(c) < 32 or 127 <= ord(c) < 160 for c in text)


def output_file(text: str) -> str:
    """argparse type of an output file or folder option: a name ('' would be taken for none) that is Unicode text
    (outputs name each other in their headers and configs, which are UTF-8)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a file name; got an empty one")
    from envs.dataset import is_valid_text  # here, not at start-up: aog check need not load numpy

    if not is_valid_text(text):
        raise argparse.ArgumentTypeError(f"{text!r} is not valid Unicode text (its bytes are not UTF-8?): give a "
                                         "name that is")
    if has_control(text):  # echoed in "wrote ...", it would drive the terminal
        raise argparse.ArgumentTypeError(f"{text!r} holds a control character (an escape, a newline): give a plain "
                                         "name")
    return text


class OutputClashError(ValueError):
    """Two outputs of one command at one path. Exit code 2."""

    exit_code = 2


def check_distinct(command: str, outputs) -> None:
    """Refuse, before any work, two outputs of one command at the same path: the later write would
    replace the earlier one, and the command would say it wrote both. ``outputs``: (what, path) pairs,
    ``what`` naming the option or the file (its default); a None path is skipped (give None for
    ``--json -``, stdout: elsewhere ``-`` is a file of that name)."""
    seen = {}
    for what, path in outputs:
        if path is None:
            continue
        key = os.path.realpath(path)
        if key in seen:
            raise OutputClashError(f"aog {command}: error: {what} {path} is also the path of {seen[key]}, which "
                                   "would be written over it: give another file name")
        seen[key] = what


def thread_count(text: str) -> int:
    """argparse type: a whole number in 1..(the CPUs this process may use): torch crashes on far more."""
    value = positive_int(text)
    cpus = usable_cpus()
    if value > cpus:
        raise argparse.ArgumentTypeError(f"expected at most {cpus}, the CPUs this process may use; got {value}")
    return value


def positive_seconds(text: str) -> float:
    """argparse type: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a number of seconds > 0; got {text!r}")
    return value

def check_start(path, model, weights) -> None:
    """Refuse a person's adapted weights (``--adapted PATH``) that do not fit ``model``, naming the file (exit 2)."""
    from predictor.adapt.base import AdaptorError
    from predictor.adapt.base import check_start as check
    from predictor.errors import ConfigError

    try:
        check(model, weights)
    except AdaptorError as exc:
        raise ConfigError(f"{path}: error: {exc}") from exc


def check_adaptation(command: str, model, steps, params) -> None:
    """Refuse, before any work, a k past the model's horizon (``steps``: the k values, empty when not
    adapting) and a ``--params`` pattern that selects no weight. Errors are ConfigErrors (exit 2)."""
    from predictor.adapt import AdaptorError, select_parameters
    from predictor.errors import ConfigError

    if steps and model.config.mode == "intention":
        raise ConfigError(f"aog {command}: error: the model is intention-only (mode intention): it predicts no "
                          "trajectory, which adaptation fits, so nothing can be adapted: use --adapt none")
    horizon = int(model.config.horizon)
    if steps and max(steps) > horizon:
        raise ConfigError(f"aog {command}: error: --steps takes integers in 1..{horizon} (the model's horizon); "
                          f"got {','.join(map(str, steps))}")
    if params is not None:
        try:
            select_parameters(model, params)
        except AdaptorError as exc:
            raise ConfigError(f"aog {command}: error: --params: {exc}") from exc
