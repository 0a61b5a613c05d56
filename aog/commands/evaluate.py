"""aog evaluate: score a trained predictor on a demonstration dataset."""

from __future__ import annotations

import sys

from . import output_file

STAGED = True  # its outputs are renamed into place together when it ends, or none is (taskgraph.atomic.staged)
HELP = "evaluate a trained predictor on demonstrations: accuracy, MSE (cm^2), per-action accuracy, plots"
DESCRIPTION = (
    "Slide windows over every episode of the dataset (as in training) and report the intention\n"
    "accuracy, the trajectory MSE in cm^2 (mean over windows of the mean over the horizon of the\n"
    "squared distance) and each action's accuracy. Saves a confusion matrix and a plot of predicted\n"
    "and true future paths into --plots (default: beside the model). The dataset must be of the\n"
    "model's task (same graph hash)."
)
EXAMPLES = [
    "aog evaluate card.pt --demos data/lefty --json lefty.json",
    "aog evaluate card.pt --demos data/lefty --adapt nrls --steps 1,2,5 --block neuron --json adapt.json",
    "aog evaluate card.pt --demos data/lefty --adapt rls,sgd,adam,nrls --steps 5",
]


def add_arguments(parser) -> None:
    parser.add_argument("model", metavar="MODEL", help="model file written by 'aog train'")
    parser.add_argument("--demos", required=True, metavar="DIR", help="dataset folder to evaluate on")
    parser.add_argument("--json", metavar="OUT", type=output_file,
                        help="also write the results as JSON to OUT ('-' for stdout)")
    parser.add_argument("--plots", metavar="DIR", type=output_file, help="folder for the confusion matrix and path plots "
                        "(default: the model's folder)")
    parser.add_argument("--min-history", dest="min_history", type=int,
                        help="real frames a window needs, 1 to the model's history length (default: the model's)")
    parser.add_argument("-q", "--quiet", action="store_true", help="print nothing but the results")
    group = parser.add_argument_group("online adaptation (streams the episodes in order: predict, score, update)")
    group.add_argument("--adapt", metavar="METHODS", help="comma list of nrls, rls, sgd, adam, none: one row per "
                       "method and k, each beside no adaptation on the same stream (the options below apply only "
                       "with it)")
    group.add_argument("--steps", type=_steps, default=None, metavar="K,K",
                       help="k-step adaptation, e.g. 1,2,5, each at most the model's horizon (default 5)")
    group.add_argument("--params", metavar="PATTERN", help="weights adapted by nrls, sgd and adam (default "
                       "encoder.weight_hh; rls adapts the last linear layer)")
    group.add_argument("--block", choices=("dense", "tensor", "neuron", "unit", "gate"),
                       help="NRLS-PAA covariance blocks (default neuron, real time; dense is exact)")
    group.add_argument("--variance-bound", type=_variance_bound, default=None, metavar="B",
                       help="NRLS-PAA: bound on P's mean variance as a multiple of p0 (default 1; 'none' is the "
                       "paper's algorithm, whose P winds up on long streams)")
    group.add_argument("--adapted", metavar="FILE",
                       help="a person's adapted weights (aog progress --save-adapted) from this model: every "
                       "adapting row starts from their mean with a fresh adaptor state, so the rows compare from "
                       "one start (aog progress --adapted carries on from the saved state), and one more row uses "
                       "them without adaptation")
    group.add_argument("--intention", choices=("adapted", "trained"),
                       help="intention accuracy from the adapted weights (default, as in the paper's Table 2) or "
                       "from the trained ones (what aog progress uses)")


def _steps(text: str) -> list[int]:
    """--steps: a comma list of integers >= 1, e.g. '1,2,5'."""
    import argparse

    try:
        steps = [int(k) for k in text.split(",") if k.strip()]
    except ValueError:
        steps = []
    if not steps or min(steps) < 1:
        raise argparse.ArgumentTypeError(f"takes a comma list of integers >= 1, e.g. 1,2,5; got {text!r}")
    return steps


#: --variance-bound none: the paper's algorithm, with no bound (None is "not given": the default, 1).
UNBOUNDED = "none"


def _variance_bound(text: str):
    """--variance-bound: a number > 0, or 'none' (:data:`UNBOUNDED`)."""
    import argparse

    if text.strip().lower() == "none":
        return UNBOUNDED
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"takes a finite number > 0 or 'none'; got {text!r}")
    return value


def plot_names(args, model_path, demos_path):
    from pathlib import Path

    folder = Path(args.plots) if args.plots else Path(model_path).parent
    stem = f"{Path(model_path).stem}-{Path(demos_path).resolve().name}"
    return folder / f"{stem}.confusion.png", folder / f"{stem}.paths.png"


def _load(args):
    """The model's graph and the model, and the dataset, checked: episodes there, labels of the graph."""


    import taskgraph as tg
    from envs.dataset import load_dataset
    from predictor.errors import ConfigError, DataError, ModelFileError
    from predictor.io import check_frame_rate, load_model, read_header

    header = read_header(args.model)
    if not isinstance(header.get("graph_text"), str):
        raise ModelFileError(f"{args.model}: error: the model's header holds no task graph (graph_text), which aog "
                             "evaluate reads the task from: the file is damaged, or was not written by aog train")
    graph = tg.parse(header["graph_text"], f"{args.model}#graph")
    model, header = load_model(args.model, graph)
    n = int(model.config.n_history)
    if args.min_history is not None and not 1 <= args.min_history <= n:
        raise ConfigError(f"aog evaluate: error: --min-history must be in 1..{n} (the model's history length); "
                          f"got {args.min_history}")
    dataset = load_dataset(args.demos, graph)
    check_frame_rate(header, dataset.fps, args.demos, args.model)
    if not dataset.episodes:
        raise DataError(f"{args.demos}: error: no episodes to evaluate on (record some with 'aog record')")
    return graph, model, header, dataset  # load_dataset has checked every label against the graph


def _check_outputs(args, **plots) -> None:
    """Refuse a bad output path before any work (else it fails after the whole evaluation); ``plots``:
    {what: path}."""
    from taskgraph.atomic import check_output

    from . import check_distinct

    check_distinct("evaluate", [*plots.items(), ("--json", None if args.json == "-" else args.json)])
    for path in (*plots.values(), None if args.json == "-" else args.json):
        if path:
            check_output(path, (args.model, args.demos, args.adapted))


def _emit(args, public: dict, table: str, written: list[str]) -> None:
    """``--json -``: the JSON alone on stdout; else the table, and the JSON file if asked. Then, on stderr,
    what was written."""
    from predictor.evaluate import to_json
    from taskgraph.atomic import write_text

    if args.json == "-":
        print(to_json(public), end="")
    else:
        print(table)
        if args.json:
            write_text(args.json, to_json(public))
            written.append(args.json)
    if not args.quiet:
        print(f"wrote {', '.join(written)}", file=sys.stderr)


def run(args) -> int:
    from predictor.errors import DataError
    from predictor.evaluate import evaluate_model, format_report, plot_confusion, plot_paths, public_result

    if args.adapt is not None:
        return run_adaptation(args)
    ignored = [f"--{name}" for name in ("params", "block", "intention", "steps", "adapted")
               if getattr(args, name) is not None]
    if args.variance_bound is not None:
        ignored.append("--variance-bound")
    if ignored:
        print(f"aog evaluate: warning: {', '.join(ignored)} appl{'ies' if len(ignored) == 1 else 'y'} only with "
              "--adapt; ignored", file=sys.stderr)
    confusion_png, paths_png = plot_names(args, args.model, args.demos)
    _check_outputs(args, **{"the confusion plot": confusion_png, "the paths plot": paths_png})
    graph, model, _, dataset = _load(args)
    try:
        result = evaluate_model(model, dataset.episodes, graph, min_history=args.min_history, keep_predictions=True)
    except DataError as exc:  # e.g. episodes too short for a window
        raise DataError(f"{args.demos}: error: {exc}") from exc
    result.update(fps=dataset.fps, horizon_frames=model.config.horizon,
                  horizon_s=model.config.horizon / dataset.fps)  # what the frames mean in time
    written = []
    if result["accuracy"] is not None:
        plot_confusion(result, confusion_png, title=f"{graph.name} on {args.demos}: accuracy {result['accuracy']:.3f}")
        written.append(str(confusion_png))
    plot_paths(result, paths_png)
    written.append(str(paths_png))
    public = public_result(result)
    public.update(model=str(args.model), demos=str(args.demos), task=graph.name, plots=written)
    _emit(args, public, format_report(result), written)
    return 0


def adaptation_rows(model, episodes, graph, methods, steps, *, block="neuron", params=None, progress=False,
                    intention="adapted", variance_bound=1.0, min_history=None, log=None, start=None):
    """One row per (method, k) on the same stream, each with its change against no adaptation.

    A figure that is undefined (a mean over no samples) is None. Raises :class:`DataError` when the
    episodes give no window to score. ``log``, when given, is called with a line after each row.
    ``start``, a person's adapted weights: every adapting row starts from them, and one more row
    uses them without adaptation (``"start": True`` in those rows); the first row stays the trained weights.
    """
    import time

    from predictor.adapt.stream import run_stream
    from predictor.errors import DataError
    from predictor.evaluate import finite_or_none

    total = 1 + (start is not None) + sum(len(steps) for m in methods if m != "none")
    began = time.perf_counter()

    def done(what: str) -> None:
        if log is not None:
            log(f"{len(streams)}/{total} streamed: {what} ({time.perf_counter() - began:.0f} s so far)")

    baseline = run_stream(model, episodes, graph, "none", k=1, min_history=min_history)
    if not baseline.samples:
        cfg = model.config
        raise DataError(f"the episodes give no windows: each needs at least "
                        f"{(cfg.min_history if min_history is None else min_history) + cfg.horizon} frames")
    rows = [finite_or_none(dict(baseline.summary(), method="none", k=None, block=None, start=False))]
    streams = {"none": baseline}
    done("no adaptation")
    if start is not None:
        kept = run_stream(model, episodes, graph, "none", k=1, min_history=min_history, intention=intention,
                          start=start)
        rows.append(finite_or_none(dict(kept.summary(baseline), method="none", k=None, block=None, start=True)))
        streams["none, adapted weights"] = kept
        done("the adapted weights, no adaptation")
    for method in methods:
        if method == "none":
            continue
        for k in steps:
            options = {"intention": intention, **({} if start is None else {"start": start})}
            if method == "nrls":
                options["block"] = block
                options["variance_bound"] = variance_bound
            if params and method in ("nrls", "sgd", "adam"):
                options["params"] = params
            result = run_stream(model, episodes, graph, method, k=k, progress=progress, min_history=min_history,
                                **options)
            rows.append(finite_or_none(dict(result.summary(baseline), method=method, k=k, block=options.get("block"),
                                            start=start is not None)))
            streams[f"{method} k={k}"] = result
            done(f"{method} k={k}")
    return rows, streams


def _progress_lines(args):
    """Where stderr is not a terminal (no progress bars), a line after each streamed setting: a long
    comparison says it is alive (unless --quiet)."""
    if args.quiet or sys.stderr.isatty():
        return None
    return lambda line: print(f"aog evaluate: {line}", file=sys.stderr, flush=True)


def run_adaptation(args) -> int:
    from pathlib import Path

    from predictor.adapt.base import ADAPTORS
    from predictor.errors import ConfigError, DataError
    from predictor.evaluate import plot_running_errors
    from predictor.io import load_adaptation

    from . import check_adaptation, check_start

    methods = [m.strip() for m in args.adapt.split(",") if m.strip()]
    bad = [m for m in methods if m not in ADAPTORS]
    if bad or not methods:
        raise ConfigError(f"aog evaluate: error: --adapt takes a comma list of {', '.join(ADAPTORS)}; "
                          f"got {args.adapt!r}")
    if args.params is not None and not {"nrls", "sgd", "adam"} & set(methods):
        raise ConfigError(f"aog evaluate: error: --params applies to nrls, sgd and adam (rls adapts the last "
                          f"linear layer); got --adapt {args.adapt}")
    nrls_only = [name for name, given in (("--block", args.block is not None),
                                          ("--variance-bound", args.variance_bound is not None)) if given]
    if nrls_only and "nrls" not in methods:
        raise ConfigError(f"aog evaluate: error: {' and '.join(nrls_only)} appl{'ies' if len(nrls_only) == 1 else 'y'} "
                          f"to nrls only; got --adapt {args.adapt}")
    steps = args.steps or [5]
    folder = Path(args.plots) if args.plots else Path(args.model).parent
    plot = folder / f"{Path(args.model).stem}-{Path(args.demos).resolve().name}.adapt.png"
    _check_outputs(args, **{"the adaptation plot": plot})
    graph, model, header, dataset = _load(args)
    check_adaptation("evaluate", model, steps if set(methods) - {"none"} else [], args.params)
    start = load_adaptation(args.adapted, header, args.model)[0] if args.adapted else None
    if start is not None:
        check_start(args.adapted, model, start)
    bound = {None: 1.0, UNBOUNDED: None}.get(args.variance_bound, args.variance_bound)
    try:
        rows, streams = adaptation_rows(model, dataset.episodes, graph, methods, steps,
                                        block=args.block or "neuron", params=args.params, progress=not args.quiet,
                                        intention=args.intention or "adapted", variance_bound=bound,
                                        min_history=args.min_history, log=_progress_lines(args), start=start)
    except DataError as exc:
        raise DataError(f"{args.demos}: error: {exc}") from exc
    plot_running_errors({name: result.sq_error_cm2 for name, result in streams.items()}, plot,
                        title=f"{graph.name} on {args.demos}", colours={"none": "black"})
    public = {"model": str(args.model), "demos": str(args.demos), "rows": rows, "plot": str(plot),
              "adapted_from": args.adapted}
    written = [str(plot)]
    table = format_rows(rows)
    if args.adapted:
        table += f"\n* starts from the adapted weights in {args.adapted}"
    _emit(args, public, table, written)
    return 0


def format_rows(rows) -> str:
    def number(value, spec):
        return "-" if value is None else format(value, spec)

    head = (f"{'method':<8}{'k':>3} {'block':<7}{'accuracy':>9}{'MSE cm^2':>10}{'vs none':>9}{'skipped':>8}"
            f"{'ms/sample':>10}")
    out = [head, "-" * len(head)]
    for r in rows:
        change = "-" if r.get("mse_change") is None else f"{100 * r['mse_change']:+.1f}%"
        method = r["method"] + ("*" if r.get("start") else "")
        out.append(f"{method:<8}{'-' if r['k'] is None else r['k']:>3} {r['block'] or '-':<7}"
                   f"{number(r.get('accuracy'), '.3f'):>9}{number(r.get('mse_cm2'), '.3f'):>10}{change:>9}"
                   f"{r.get('skipped', 0):>8}{number(r.get('ms_per_sample'), '.2f'):>10}")
    return "\n".join(out)
