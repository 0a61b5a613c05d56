"""aog evaluate: score a trained predictor on a demonstration dataset."""

from __future__ import annotations

HELP = "evaluate a trained predictor on demonstrations: accuracy, MSE (cm^2), per-action accuracy, plots"
DESCRIPTION = (
    "Slide windows over every episode of the dataset (as in training) and report the intention\n"
    "accuracy, the trajectory MSE in cm^2 (mean over windows of the mean over the horizon of the\n"
    "squared distance) and each action's accuracy. Saves a confusion matrix and a plot of predicted\n"
    "and true future paths into --plots (default: beside the model). The dataset must be of the\n"
    "model's task (same graph hash)."
)
EXAMPLES = [
    "aog evaluate card.pt --demos demos/card_test",
    "aog evaluate card.pt --demos demos/card_test --json card_test.json",
    "aog evaluate card.pt --demos demos/card_test --plots eval/ --quiet",
]


def add_arguments(parser) -> None:
    parser.add_argument("model", metavar="MODEL", help="model file written by 'aog train'")
    parser.add_argument("--demos", required=True, metavar="DIR", help="dataset folder to evaluate on")
    parser.add_argument("--json", metavar="OUT", help="also write the results as JSON to OUT ('-' for stdout)")
    parser.add_argument("--plots", metavar="DIR", help="folder for the confusion matrix and path plots "
                        "(default: the model's folder)")
    parser.add_argument("--min-history", dest="min_history", type=int,
                        help="real frames a window needs (default: the model's)")
    parser.add_argument("--quiet", action="store_true", help="print nothing but the results")


def plot_names(args, model_path, demos_path):
    from pathlib import Path

    folder = Path(args.plots) if args.plots else Path(model_path).parent
    stem = f"{Path(model_path).stem}-{Path(demos_path).resolve().name}"
    return folder / f"{stem}.confusion.png", folder / f"{stem}.paths.png"


def run(args) -> int:
    import json
    import sys

    import taskgraph as tg
    from envs.dataset import load_dataset
    from predictor.evaluate import evaluate_model, format_report, plot_confusion, plot_paths, public_result
    from predictor.io import load_model, read_header
    from taskgraph.atomic import write_text

    header = read_header(args.model)
    graph = tg.parse(header["graph_text"], f"{args.model}#graph")
    model, header = load_model(args.model, graph)
    dataset = load_dataset(args.demos, graph)
    result = evaluate_model(model, dataset.episodes, graph, min_history=args.min_history, keep_predictions=True)
    confusion_png, paths_png = plot_names(args, args.model, args.demos)
    written = []
    if result["accuracy"] is not None:
        plot_confusion(result, confusion_png, title=f"{graph.name} on {args.demos}: accuracy {result['accuracy']:.3f}")
        written.append(str(confusion_png))
    plot_paths(result, paths_png)
    written.append(str(paths_png))
    public = public_result(result)
    public.update(model=str(args.model), demos=str(args.demos), task=graph.name, plots=written)
    if args.json == "-":
        print(json.dumps(public, indent=2))
        return 0
    print(format_report(result))
    if args.json:
        write_text(args.json, json.dumps(public, indent=2) + "\n")
    if not args.quiet:
        print(f"wrote {', '.join(written + ([args.json] if args.json else []))}", file=sys.stderr)
    return 0
