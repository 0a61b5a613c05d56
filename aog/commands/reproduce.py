"""aog reproduce: the paper's Table 1 (single-task vs multi-task) on the public Kinect file."""

from __future__ import annotations

from . import output_file, positive_int, thread_count

STAGED = True  # its outputs are renamed into place together when it ends, or none is (taskgraph.atomic.staged)
HELP = "reproduce the paper's Tables 1 and 2 on the public Kinect dataset file (trains three models, adapts one)"
DESCRIPTION = (
    "Import the public dataset (a joblib pickle, through the same importer as 'aog record\n"
    "--from-kinect'; loading a pickle can run code, so only use files you trust), train the\n"
    "single-task intention model, the single-task trajectory model and the multi-task model on\n"
    "'train' with early stopping on 'valid', and evaluate them on 'test' (actor B) when the file\n"
    "has it, otherwise on 'valid' (it says so). Prints Table 1 beside the paper's numbers, then Table 2:\n"
    "the multi-task model streamed over the evaluation clips without adaptation and with 1-, 2- and\n"
    "5-step NRLS-PAA (neuron-decoupled P by default; --exact for the dense P)."
)
EXAMPLES = [
    "aog reproduce --data ../shared/data/human_kinect_actorA.pkl",
    "aog reproduce --data ../shared/data/human_kinect_actorA.pkl --json table1.json --seeds 3",
    "aog reproduce --data ../shared/data/human_kinect_actorA.pkl --epochs 5 --quiet",
]


def add_arguments(parser) -> None:
    parser.add_argument("--data", required=True, metavar="FILE.pkl", help="the public Kinect dataset file")
    parser.add_argument("--json", metavar="OUT", type=output_file,
                        help="also write the results as JSON to OUT ('-' for stdout)")
    parser.add_argument("--seeds", type=positive_int, default=1, help="train each model with seeds 0..N-1 (default 1)")
    parser.add_argument("--task", metavar="TASK.aog", help="task file (default: the bundled card-making task)")
    parser.add_argument("--config", metavar="YAML", help="config file for all three models (as for 'aog train')")
    parser.add_argument("--epochs", type=positive_int, help="at most this many epochs per model")
    parser.add_argument("--threads", type=thread_count, help="torch threads, at most the CPUs this process may use "
                        "(default: torch's choice)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars or per-model lines")
    parser.add_argument("--exact", action="store_true", help="Table 2 with the dense P of Algorithm 1 (slow) "
                        "instead of the real-time neuron-decoupled P")
    parser.add_argument("--no-table2", action="store_true", help="skip Table 2 (online adaptation)")


def run(args) -> int:
    import dataclasses
    import sys

    import taskgraph as tg
    from predictor.config import PredictorConfig, TrainConfig, load_config
    from predictor.evaluate import to_json
    from predictor.reproduce import default_task_path, format_table1, format_table2, reproduce_table1
    from taskgraph.atomic import check_output, write_text

    if args.json and args.json != "-":
        check_output(args.json, (args.data, args.task, args.config))  # before three trainings
    graph = tg.load(args.task or default_task_path())
    config, train = load_config(args.config) if args.config else (PredictorConfig(), TrainConfig())
    if args.epochs is not None:
        train = dataclasses.replace(train, epochs=args.epochs)
    if args.threads is not None:
        train = dataclasses.replace(train, threads=args.threads)
    log = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    result = reproduce_table1(args.data, graph=graph, seeds=args.seeds, config=config, train=train,
                              quiet=args.quiet, log=log, table2=not args.no_table2, exact=args.exact)
    text = to_json(result).rstrip("\n")
    if args.json == "-":
        print(text)
        return 0
    print(format_table1(result))
    if result.get("table2"):
        print()
        print(format_table2(result["table2"], result["seeds"]))
    if args.json:
        write_text(args.json, text + "\n")
    return 0
