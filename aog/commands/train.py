"""aog train: train one intention-and-trajectory predictor for a task on a demonstration dataset."""

from __future__ import annotations

import argparse
import sys

from . import non_negative_int, output_file, positive_int, positive_seconds, thread_count

STAGED = True  # its outputs are renamed into place together when it ends, or none is (taskgraph.atomic.staged)
HELP = "train the multi-task intention and trajectory predictor for a task on recorded demonstrations"
DESCRIPTION = (
    "Train the paper's encoder-decoder-classifier on a dataset folder of demonstrations of the task\n"
    "(as written by 'aog record'). Defaults are the paper's (Adam, lr 0.01, batch 128, gamma 0.5),\n"
    "plus gradient clipping, a plateau learning-rate schedule, augmentation, a moving average of the\n"
    "weights (what is validated and saved) and early stopping on held-out episodes (or on --valid DIR).\n"
    "Writes MODEL, and beside it MODEL_STEM.curve.png (training curves) and\n"
    "MODEL_STEM.config.yaml (the resolved configuration). Config precedence: flags > --config > defaults."
)
EXAMPLES = [
    "aog train tasks/card_making.aog --demos data/card --out card.pt",
    ("aog train tasks/card_making.aog --demos data/card --mode intention --no-augment --epochs 30"
     " --out card_int.pt"),
    "aog train tasks/card_making.aog --demos data/kinect --chain 40 --out kinect.pt",
]

#: flag dest -> (config section, key)
_OVERRIDES = {
    "mode": ("model", "mode"), "score": ("model", "score"), "output": ("model", "output"),
    "input_frame": ("model", "input_frame"), "hidden": ("model", "hidden"), "gamma": ("model", "gamma"),
    "min_history": ("model", "min_history"),
    "epochs": ("train", "epochs"), "lr": ("train", "lr"), "batch_size": ("train", "batch_size"),
    "seed": ("train", "seed"), "patience": ("train", "patience"), "threads": ("train", "threads"),
    "max_seconds": ("train", "max_seconds"), "compile": ("train", "compile"), "ema_decay": ("train", "ema_decay"),
}


def add_arguments(parser) -> None:
    from predictor.config import COMPILE_MODES

    parser.add_argument("task", metavar="TASK.aog", help="the task file the demonstrations belong to")
    parser.add_argument("--demos", required=True, metavar="DIR", help="dataset folder of training demonstrations")
    parser.add_argument("--valid", metavar="DIR", help="dataset folder for early stopping (default: hold out "
                        "a stratified 20%% of --demos episodes)")
    parser.add_argument("--out", required=True, metavar="MODEL", type=output_file, help="model file to write (e.g. card.pt)")
    parser.add_argument("--chain", type=positive_int, metavar="N",
                        help="train on N whole-task episodes chained from the action clips of --demos (and N/4 "
                        "from those of --valid), as 'aog progress --episodes' streams them: each clip moved to "
                        "start where the previous ended. A model of single clips reads such a stream poorly "
                        "when every clip starts at a rest position (the public data). Task episodes beside "
                        "the clips are used as they are; a dataset of task episodes only is refused (train on it "
                        "without --chain). Executions that need an action without clips (an unrecorded '|' "
                        "alternative) are left out, and a note says so")
    parser.add_argument("--config", metavar="YAML", help="config file: keys of PredictorConfig/TrainConfig, "
                        "flat or under model:/train:")
    group = parser.add_argument_group("model (override --config)")
    group.add_argument("--mode", choices=("multi", "intention", "trajectory"), help="multi (default) or a "
                       "single-task baseline")
    group.add_argument("--score", choices=("dot", "general", "cosine"), help="attention score (default general)")
    group.add_argument("--output", choices=("velocity", "position"), help="what the decoder emits (default velocity)")
    group.add_argument("--input-frame", dest="input_frame", choices=("absolute", "relative"),
                       help="positions as observed or relative to the last observed one")
    group.add_argument("--hidden", type=int, help="GRU units D (default 64)")
    group.add_argument("--gamma", type=float, help="loss weight of the cross-entropy (default 0.5)")
    group.add_argument("--min-history", dest="min_history", type=int,
                       help="real frames a window needs; shorter histories are padded (default 10)")
    group = parser.add_argument_group("training (override --config)")
    group.add_argument("--epochs", type=int, help="at most this many epochs (default 20)")
    group.add_argument("--lr", type=float, help="Adam learning rate (default 0.01)")
    group.add_argument("--batch-size", dest="batch_size", type=int, help="default 128")
    group.add_argument("--patience", type=int, help="early-stopping patience in epochs (default 6)")
    group.add_argument("--seed", type=non_negative_int, help="default 0")
    group.add_argument("--threads", type=thread_count, help="torch threads, at most the CPUs this process may use "
                       "(default: torch's choice)")
    group.add_argument("--max-seconds", dest="max_seconds", type=positive_seconds,
                       help="stop training after the batch that ends past this many seconds, then validate "
                       "and keep the best epoch (default: no limit)")
    group.add_argument("--ema-decay", dest="ema_decay", type=float,
                       help="validate and save a moving average of the weights, e <- d e + (1 - d) w after each "
                            "step, instead of the last step's weights (default 0.995; 0 turns it off)")
    group.add_argument("--compile", choices=COMPILE_MODES,
                       help="torch.compile the training step, about 2x faster per step; the first run of a model "
                            "shape on a machine spends about 50 s compiling (torch caches it). auto (default): for "
                            "runs of 5000+ batches, which repay even that, when a C++ compiler is on PATH; actor A's "
                            "2500 train in 56 s eager. on: to train the same shape again (31 s once cached)")
    group.add_argument("--augment", action=argparse.BooleanOptionalAction, default=None,
                       help="perturb training episodes each epoch: shift, rotation, scaling, time warping, bent "
                       "arcs, moved items (default: on)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar or progress lines on stderr (errors "
                        "and warnings still print there); the results still go to stdout")


def resolve_config(args):
    """PredictorConfig and TrainConfig from defaults, then --config, then the flags."""
    from predictor.config import check_threads, config_from_dict, config_to_dict, load_config
    from predictor.errors import ConfigError

    if args.config:
        model, train = load_config(args.config)
        values = config_to_dict(model, train)
    else:
        values = {"model": {}, "train": {}}
    for dest, (section, key) in _OVERRIDES.items():
        value = getattr(args, dest, None)
        if value is not None:
            values[section][key] = value
    if getattr(args, "augment", None) is not None:
        augment = dict(values["train"].get("augment") or {})
        augment["enabled"] = bool(args.augment)
        values["train"]["augment"] = augment
    try:
        model, train = config_from_dict(values)
    except ConfigError as exc:  # a file's own values were checked by load_config: this is a flag's
        raise ConfigError(f"aog train: error: {exc}") from exc
    try:
        check_threads(train.threads)  # after the flags: --threads overrides a config saved on a bigger machine
    except ConfigError as exc:  # --threads itself is bounded when parsed: this is the file's
        raise ConfigError(f"{args.config}: error: {exc}") from exc
    return model, train


SIDECARS = (".curve.png", ".config.yaml")  # written beside a model: card.pt -> card.curve.png, card.config.yaml


def sidecar(model_path, suffix: str):
    """``card.pt`` -> ``card.curve.png`` etc., beside the model."""
    from pathlib import Path

    path = Path(model_path)
    return path.with_name(path.stem + suffix)


def run(args) -> int:
    from pathlib import Path

    import numpy as np
    import yaml

    import taskgraph as tg
    from envs.chain import left_out_note, with_clips_chained
    from envs.dataset import load_dataset
    from predictor.config import config_to_dict
    from predictor.errors import DataError
    from predictor.io import model_header, same_frame_rate, save_model
    from predictor.online import action_frames
    from predictor.train import plot_training_curve, train_model
    from taskgraph.atomic import check_output, write_text

    for suffix in SIDECARS:  # m.curve.png as a model would replace model m's curve
        if str(args.out).endswith(suffix):
            raise DataError(f"aog train: error: --out {args.out} is named like the {suffix} side file of a model "
                            f"(aog train writes one beside each): give the model another name, e.g. ending in .pt")
    curve, config_file = (sidecar(args.out, suffix) for suffix in SIDECARS)
    inputs = (args.task, args.demos, args.valid)  # an output may not overwrite one of these
    for path in (args.out, curve, config_file):  # before any work: a bad output must not cost a training run
        # --config may be the side file of --out (retraining with the config a run saved): it is read first,
        # and rewritten with the new run's, like the model it describes
        check_output(path, inputs=inputs if path == config_file else (*inputs, args.config))
    graph = tg.load(args.task)
    config, train = resolve_config(args)
    demos = load_dataset(args.demos, graph)
    episodes, fps = demos.episodes, demos.fps
    valid = None
    if args.valid:
        held = load_dataset(args.valid, graph)
        if not same_frame_rate(held.fps, fps):
            raise DataError(f"{args.valid}: error: recorded at {held.fps:g} Hz, and --demos {args.demos} at {fps:g} "
                            "Hz: a model's windows are counted in frames, so validate on data of the rate it trains on")
        valid = held.episodes
        if Path(args.valid).resolve() == Path(args.demos).resolve():
            print(f"aog train: warning: --valid {args.valid} is the --demos dataset: early stopping then watches the "
                  "episodes it trains on, so it stops late or never; leave --valid out to hold some of them out",
                  file=sys.stderr)
    if args.chain:
        if not any(ep.kind == "action" for ep in episodes):
            raise DataError(f"{args.demos}: error: --chain needs action clips to chain; the dataset holds only "
                            "task episodes (train on them as they are, without --chain)")
        episodes = with_clips_chained(episodes, graph, count=args.chain, seed=train.seed, where=str(args.demos))
        if valid is not None:
            valid = with_clips_chained(valid, graph, count=max(1, args.chain // 4), seed=train.seed + 1,
                                       where=str(args.valid))
        notes = [left_out_note(episodes, args.demos)] + ([] if valid is None else [left_out_note(valid, args.valid)])
        for note in notes:
            if note is not None and not args.quiet:
                print(f"aog train: {note}", file=sys.stderr)
    seen = {int(label) for ep in episodes for label in np.unique(ep.labels[ep.valid])}
    unseen = [a for a in graph.actions if graph.labels[a] not in seen]
    if unseen and not args.chain and not args.quiet:  # --chain says it in its own note
        print(f"aog train: note: {args.demos} has no frame of action(s) {', '.join(unseen)}: the model will not "
              "learn to recognise them, and the graph decoder gives them the mean duration of the others",
              file=sys.stderr)
    if not args.quiet:
        print(f"training a {config.mode} model for task {graph.name!r} on {len(episodes)} episodes from {args.demos}"
              + (f" ({args.chain} chained from its clips)" if args.chain else ""), file=sys.stderr)
    result = train_model(episodes, graph, config, train, valid_episodes=valid, quiet=args.quiet,
                         source=args.demos, valid_source=args.valid)
    best = result.history[result.best_epoch - 1] if result.best_epoch else result.history[-1]
    training = {
        "demos": str(args.demos), "valid": str(args.valid) if args.valid else f"held-out {train.valid_fraction:.0%}",
        "chained_episodes": args.chain,
        "train_episodes": result.train_episodes, "valid_episodes": result.valid_episodes,
        "train_windows": result.train_windows, "valid_windows": result.valid_windows,
        "epochs": len(result.history), "best_epoch": result.best_epoch, "stopped": result.stopped,
        "seconds": round(result.seconds, 2), "compiled": result.compiled,
        "val_acc": best["val_acc"], "val_mse_cm2": best["val_mse_cm2"],
        "history": result.history,
    }
    # the three files are renamed into place together when the command ends (STAGED), or none is
    plot_training_curve(result.history, curve, title=f"{graph.name}: {config.mode} model")
    write_text(config_file, "# resolved configuration of " + str(args.out) + "\n"
               + yaml.safe_dump(config_to_dict(config, train), sort_keys=False))
    durations = action_frames(episodes, graph).tolist()  # the graph decoder's dwell times (aog progress)
    save_model(args.out, result.model, model_header(graph, result.model, train, training=training,
                                                    action_frames=durations, fps=fps))
    why = {"early": "stopped early", "time": "stopped at the time limit", "epochs": "all epochs"}[result.stopped]
    lines = [(f"wrote {args.out} ({len(result.history)} epochs, {why}; best epoch {result.best_epoch}; "
              f"{result.seconds:.1f} s{', compiled' if result.compiled else ''})")]
    if config.mode != "trajectory":
        lines.append(f"validation intention accuracy: {best['val_acc']:.4f}")
    if config.mode != "intention":
        lines.append(f"validation MSE: {best['val_mse_cm2']:.3f} cm^2")
    lines.append(f"wrote {curve} and {config_file}")
    print("\n".join(lines))
    return 0
