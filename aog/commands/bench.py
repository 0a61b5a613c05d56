"""aog bench: performance benchmarks, one subcommand each (``adapt``, ``online``).

Each benchmark is a module of the source tree's ``bench/`` folder with ``run_bench(**options) -> dict``
and ``format_table(result) -> str``; :data:`BENCHMARKS` maps the subcommand to it, to the function
that adds its options and to the one that checks them and returns ``run_bench``'s keyword arguments.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import sys
from pathlib import Path

from predictor.config import usable_cpus  # light: no torch

HELP = "run a performance benchmark (adapt: the NRLS-PAA update; online: the whole per-frame step)"
DESCRIPTION = (
    "Run one of the project's benchmarks and print its table (or JSON with --json).\n"
    "  adapt   ms per sample of an NRLS-PAA update (Jacobian + gain + P update) for W^O (192 parameters)\n"
    "          and the encoder's W_hh (12288), k = 1, 2, 5, dense and decoupled P, 1 and 2 threads, the\n"
    "          memory of P, and a plain reference implementation timed in the same run (~3 min).\n"
    "  online  ms per frame of the full online step (prediction + NRLS-PAA + graph decoding + tracking)\n"
    "          on a synthetic whole-task stream, 1 and 2 threads (target >= 100 frames per second);\n"
    "          with --model and --task, of your own trained model, against its frame rate."
)
EXAMPLES = [
    "aog bench adapt",
    "aog bench adapt --json > adapt.json",
    "aog bench adapt --sizes 192 --threads 1 --quick",
    "aog bench online",
    "aog bench online --threads 1 --frames 300 --json",
    "aog bench online --model my_task.pt --task my_task.aog",
]

ROOT = Path(__file__).resolve().parents[2]


class BenchError(Exception):
    """A benchmark cannot run (bad option, missing source tree). Exit code 2."""

    exit_code = 2


def _usage_error(args, message: str) -> BenchError:
    """An invalid option, reported as argparse reports one: the benchmark's usage line, then
    ``aog bench NAME: error: MESSAGE``."""
    return BenchError(f"{args.bench_usage}aog bench {args.benchmark}: error: {message}")


def _int_list(args, text: str, what: str, allowed=None) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        values = ()
    if not values or (allowed is not None and any(v not in allowed for v in values)) or min(values) < 1:
        choices = f" from {', '.join(map(str, allowed))}" if allowed is not None else " of integers >= 1"
        raise _usage_error(args, f"{what} must be a comma-separated list{choices}; got {text!r}")
    return values


def _threads(args) -> tuple[int, ...]:
    """--threads, refused above the CPUs this process may use: more threads only time the contention."""
    values = _int_list(args, args.threads, "--threads")
    cpus = usable_cpus()
    if max(values) > cpus:
        raise _usage_error(args, f"--threads must be at most {cpus}, the CPUs this process may use; got "
                           f"{args.threads!r}")
    return values


def _add_adapt(parser) -> None:
    parser.add_argument("--json", action="store_true", help="print the results as JSON instead of the table")
    parser.add_argument("--sizes", default="192,12288",
                        help="adapted layers by size: 192 (decoder.out.weight) and/or 12288 (encoder.weight_hh)")
    parser.add_argument("--steps", default="1,2,5", help="k values (stacked steps), default 1,2,5")
    parser.add_argument("--blocks", default="dense,neuron", help="P layouts: dense, tensor, neuron, unit, gate")
    parser.add_argument("--threads", default="1,2",
                        help="torch thread counts, each at most the CPUs this process may use (default 1,2)")
    parser.add_argument("--samples", type=int, default=None, help="timed updates per setting (default: by size)")
    parser.add_argument("--reference-samples", type=int, default=None,
                        help="timed reference updates per setting (default: by size; 0 skips the reference)")
    parser.add_argument("--compile", action="store_true",
                        help="also build the Jacobian with torch.compile (about 25 s more per setting)")
    parser.add_argument("--quick", action="store_true", help="a few samples per setting (a smoke run, ~35 s on an idle 2-core machine)")


def _adapt_options(args) -> dict:
    blocks = tuple(b.strip() for b in args.blocks.split(",") if b.strip())
    bad = [b for b in blocks if b not in ("dense", "tensor", "neuron", "unit", "gate")]
    if not blocks or bad:
        raise _usage_error(args, f"--blocks must list some of dense, tensor, neuron, unit, gate; got {args.blocks!r}")
    for name in ("samples", "reference_samples"):
        value = getattr(args, name)
        if value is not None and value < (1 if name == "samples" else 0):
            raise _usage_error(args, f"--{name.replace('_', '-')} must be >= {1 if name == 'samples' else 0}; "
                               f"got {value}")
    log = None if args.json else (lambda r: print(f"  {r['params']:>5} k={r['k']} {r['block']:<6} t={r['threads']}: "
                                                  f"{r['median_ms']:.2f} ms", file=sys.stderr, flush=True))
    return {"sizes": _int_list(args, args.sizes, "--sizes", (192, 12288)),
            "steps": _int_list(args, args.steps, "--steps", tuple(range(1, 11))), "blocks": blocks,
            "threads": _threads(args), "samples": args.samples, "reference_samples": args.reference_samples,
            "quick": args.quick, "compile": args.compile, "log": log}


def _add_online(parser) -> None:
    parser.add_argument("--json", action="store_true", help="print the results as JSON instead of the table")
    parser.add_argument("--frames", type=int, default=600, help="timed frames per setting (default 600)")
    parser.add_argument("--threads", default="1,2",
                        help="torch thread counts, each at most the CPUs this process may use (default 1,2)")
    parser.add_argument("--block", default="neuron", choices=("dense", "tensor", "neuron", "unit", "gate"),
                        help="NRLS-PAA covariance blocks (default neuron)")
    parser.add_argument("--steps", type=int, default=5, help="k (default 5)")
    parser.add_argument("--model", metavar="MODEL",
                        help="time this trained model (aog train) instead of an untrained card-task one, on a "
                        "random walk of the wrist; needs --task")
    parser.add_argument("--task", metavar="TASK.aog", help="the task --model was trained for")


def _online_options(args) -> dict:
    if args.frames < 1:
        raise _usage_error(args, f"--frames must be >= 1; got {args.frames}")
    if not 1 <= args.steps <= 10:
        raise _usage_error(args, f"--steps must be in 1..10; got {args.steps}")
    if (args.model is None) != (args.task is None):
        raise _usage_error(args, "--model and --task go together: the model, and the task file it was trained for")
    return {"frames": args.frames, "threads": _threads(args), "block": args.block, "k": args.steps,
            "model_path": args.model, "task_path": args.task}


#: subcommand -> (module in bench/, help, add-arguments function, options function: checks them, gives run_bench's)
BENCHMARKS = {
    "adapt": ("adapt_bench", "NRLS-PAA update speed: 192 and 12288 parameters, k = 1, 2, 5, dense and decoupled",
              _add_adapt, _adapt_options),
    "online": ("online_bench", "the full online step per frame: prediction + NRLS-PAA (k=5, decoupled) + graph "
               "decoding + tracking", _add_online, _online_options),
}


def add_arguments(parser) -> None:
    import argparse

    sub = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for name, (_, help_text, add, _) in BENCHMARKS.items():
        p = sub.add_parser(name, help=help_text, description=help_text,
                           formatter_class=argparse.RawDescriptionHelpFormatter,
                           epilog="examples:\n" + "\n".join(f"  {e}" for e in EXAMPLES if f" {name}" in e))
        p.add_argument("--traceback", action="store_true", default=argparse.SUPPRESS,
                       help="show the full traceback of an error")
        add(p)
        p.set_defaults(bench_usage=p.format_usage())


def load_benchmark(module_name: str):
    """Import ``bench/<module_name>.py``: as a package module if ``bench`` is importable, else from the source tree."""
    try:
        return importlib.import_module(f"bench.{module_name}")
    except ModuleNotFoundError:
        pass
    path = ROOT / "bench" / f"{module_name}.py"
    if not path.is_file():
        raise BenchError(f"aog bench: error: the benchmarks live in the source tree's bench/ folder, which is not "
                         f"here ({path}); run aog bench from a checkout of the project")
    spec = importlib.util.spec_from_file_location(f"_aog_bench_{module_name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run(args) -> int:
    module_name, _, _, options = BENCHMARKS[args.benchmark]
    kwargs = options(args)  # before the import: a bad option costs nothing
    module = load_benchmark(module_name)
    result = module.run_bench(**kwargs)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(module.format_table(result))
    return 0
