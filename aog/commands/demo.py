"""aog demo: the whole system on a fresh machine, what `make demo` runs."""

from __future__ import annotations

import os
import shlex
import sys
import time
from pathlib import Path

from . import non_negative_int, output_file, positive_int, positive_seconds

HELP = "the main job: record demos, train a predictor, stream a new person with and without NRLS-PAA"
DESCRIPTION = (
    "Show the whole system with nothing downloaded: check and draw the card-making task, record synthetic\n"
    "demonstrations of one subject, train the multi-task predictor, then stream whole-task episodes of a\n"
    "different subject with and without NRLS-PAA and with raw vs graph-decoded intentions. Prints one table\n"
    "(accuracy, MSE cm^2, progress error, ms per frame) and saves the plots into the output folder, with the\n"
    "model and the new person's adaptation (new_person.adapted.pt: aog progress --adapted carries on from it).\n"
    "--data FILE.pkl does the same on the public Kinect dataset: train on whole-task episodes chained from\n"
    "its 'train' clips (--train-episodes of them) and stream episodes chained from its 'test' clips (a new\n"
    "person), or from 'valid' when it has no test.\n"
    "Loading a pickle can run code: pass only a file you trust."
)
EXAMPLES = [
    "aog demo",
    "aog demo --out demo-output --train-subject steady --test-subject lefty",
    "aog demo --data ../shared/data/human_kinect_actorA.pkl --out demo-kinect",
]



class DemoError(Exception):
    """An option of aog demo is invalid. Exit code 2."""

    exit_code = 2


def add_arguments(parser) -> None:
    parser.add_argument("--task", help="task file (default: the bundled card task)")
    parser.add_argument("--out", default="demo-output", type=output_file, help="output folder (default: demo-output); a rerun replaces "
                        "what an earlier one wrote there, its demos/ dataset included")
    parser.add_argument("--data", metavar="FILE.pkl", help="use the public Kinect dataset file instead of synthetic subjects")
    parser.add_argument("--train-subject", default="steady", help="synthetic subject to learn from (default steady)")
    parser.add_argument("--test-subject", default="lefty", help="the new person streamed online (default lefty)")
    parser.add_argument("--train-episodes", type=positive_int, default=40,
                        help="synthetic demos recorded, or with --data whole-task episodes chained (default 40)")
    parser.add_argument("--test-episodes", type=positive_int, default=3, help="whole-task episodes streamed (default 3)")
    parser.add_argument("--epochs", type=positive_int, default=15,
                        help="training epochs (default 15: about 50 s on 2 cores; a fixed count gives the same "
                        "model and table on every run)")
    parser.add_argument("--train-seconds", type=positive_seconds, default=100.0,
                        help="stop training after the batch that ends past this many seconds, compiling "
                        "included, so that a slower machine still finishes within 3 minutes (default 100)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="seed of every random choice (default 0)")


def _say(text: str) -> None:
    print(text, flush=True)


def run(args) -> int:
    import numpy as np
    import torch

    import taskgraph as tg
    from envs.chain import chain_episodes
    from envs.dataset import open_writer, read_manifest
    from predictor.config import PredictorConfig, TrainConfig, usable_cpus
    from predictor.evaluate import plot_running_errors, to_json
    from predictor.io import model_header, read_header, save_adaptation, save_model
    from predictor.online import OnlinePipeline, action_frames
    from predictor.train import plot_training_curve, train_model
    from predictor.whole_task import whole_task_metrics
    from taskgraph.atomic import check_output, write_text
    from taskgraph.draw import draw_graph

    from .check import summary
    from .progress import plot_timeline

    started = time.perf_counter()
    threads = min(2, usable_cpus())
    torch.set_num_threads(threads)
    # every input and option is checked, and the demonstrations made, before anything is written
    out = Path(args.out)
    if args.task is None:
        from envs import CARD_TASK

        args.task = str(CARD_TASK)
    graph = tg.load(args.task)
    outputs = {name: out / name for name in (f"{graph.name}_graph.png", "model.pt", "training_curve.png",
                                             "timeline.png", "adaptation_error.png", "new_person.adapted.pt",
                                             "summary.json")}
    inputs = (args.task, args.data)
    for path in outputs.values():
        check_output(path, inputs=inputs)
    demos = out / "demos"
    # refuses a file, or a folder that is not a dataset of this task; writes nothing (the dataset is replaced)
    open_writer(demos, graph, check_episodes=False)
    for option, path in (("--task", args.task), ("--data", args.data)):
        if path is not None and demos.resolve() in Path(path).resolve().parents:
            raise DemoError(f"aog demo: error: {option} {path} is inside {demos}, which the demo replaces with its "
                            "demonstrations: move it or give another --out")
    if args.data:
        from envs.errors import MissingSplitError
        from envs.importers import import_kinect

        # Train on whole-task episodes chained like the stream: every public clip starts at the
        # rest position, so a chained clip is moved by some 20 cm and a model of unmoved clips
        # reads it wrongly (actor A's valid clips chained: accuracy 0.30 against 0.92).
        train_clips, valid_clips = import_kinect(args.data, "train"), import_kinect(args.data, "valid")
        train_eps = chain_episodes(train_clips, graph, args.train_episodes, args.seed + 1,
                                   where=f"{args.data} (split 'train')")
        try:
            test_clips, test_from = import_kinect(args.data, "test"), "test (actor B, a new person)"
            valid_eps = chain_episodes(valid_clips, graph, max(args.test_episodes, 5), args.seed + 2,
                                       where=f"{args.data} (split 'valid')")
        except MissingSplitError:  # stream actor A's validation clips instead, and say so
            test_clips, test_from = valid_clips, "valid (actor A: the file has no test split)"
            valid_eps = None  # early stopping then holds out some of the chained training episodes
        test_eps = chain_episodes(test_clips, graph, args.test_episodes, args.seed,
                                  where=f"{args.data} (split {'test' if test_from.startswith('test') else 'valid'!r})")
        source = (f"Kinect file {args.data}: {len(train_clips)} train clips chained into whole-task episodes; "
                  f"streaming {test_from}")
        streamed = "actor B, the new person" if test_clips is not valid_clips else "actor A's validation clips"
    else:
        from envs.synthetic import SUBJECTS, synthesize_episodes

        for option, name in (("--train-subject", args.train_subject), ("--test-subject", args.test_subject)):
            if name not in SUBJECTS:
                raise DemoError(f"aog demo: error: {option} must be one of {', '.join(SUBJECTS)}; got {name!r}")
        train_eps = synthesize_episodes(graph, subject=args.train_subject, episodes=args.train_episodes,
                                        seed=args.seed)
        valid_eps = None
        test_eps = synthesize_episodes(graph, subject=args.test_subject, episodes=args.test_episodes,
                                       seed=args.seed + 1000)
        source = f"synthetic: learn from {args.train_subject!r}, stream the new person {args.test_subject!r}"
        streamed = "the new person"
    if valid_eps is None and args.train_episodes < 2:  # early stopping holds some of them out
        raise DemoError(f"aog demo: error: --train-episodes must be at least 2 when validation episodes are held "
                        f"out of them{' (the file has no test split)' if args.data else ''}; got {args.train_episodes}")

    out.mkdir(parents=True, exist_ok=True)
    info = summary(graph)
    _say(f"== 1. task {graph.name}: {len(info['actions'])} actions, {info['plans']} plan, "
         f"{info['executions']} executions")
    picture = outputs[f"{graph.name}_graph.png"]
    draw_graph(graph, picture)
    _say(f"   wrote {picture}")

    # 2. demonstrations: exactly the episodes trained on, replacing those of an earlier run
    _replace_dataset(demos, graph, train_eps)
    _say(f"== 2. demonstrations ({source}): {len(train_eps)} episodes, "
         f"{sum(e.frames for e in train_eps)} frames, in {demos}")

    # 3. training
    train_cfg = TrainConfig(epochs=args.epochs, max_seconds=args.train_seconds, seed=args.seed, threads=threads)
    sources = {}  # where the Kinect file's clips came from, for the errors of training
    if args.data:
        sources = {"source": f"{args.data} (split 'train', chained)",
                   "valid_source": None if valid_eps is None else f"{args.data} (split 'valid', chained)"}
    result = train_model(train_eps, graph, PredictorConfig(), train_cfg, valid_episodes=valid_eps, **sources)
    durations = action_frames(train_eps, graph)
    model_path = outputs["model.pt"]
    # an earlier run's adaptation belongs to the model replaced here: gone with it, not left beside the new one
    outputs["new_person.adapted.pt"].unlink(missing_ok=True)
    best = result.history[result.best_epoch - 1] if result.best_epoch else result.history[-1]
    save_model(model_path, result.model, model_header(
        graph, result.model, train_cfg, action_frames=durations.tolist(), fps=read_manifest(demos)["fps"],
        training={"epochs": len(result.history), "best_epoch": result.best_epoch, "seconds": round(result.seconds, 1),
                  "val_acc": best["val_acc"], "val_mse_cm2": best["val_mse_cm2"], "history": result.history}))
    curve = outputs["training_curve.png"]
    plot_training_curve(result.history, curve, title=f"{graph.name}: training on {args.data or args.train_subject}")
    _say(f"== 3. trained in {result.seconds:.0f} s ({len(result.history)} epochs, best {result.best_epoch}): "
         f"validation accuracy {best['val_acc']:.3f}, MSE {best['val_mse_cm2']:.2f} cm^2; wrote {model_path}, {curve}")
    if result.stopped == "time":
        print(f"aog demo: warning: training stopped at the --train-seconds limit ({args.train_seconds:g} s) after "
              f"{len(result.history)} of {args.epochs} epochs, so the table below comes from an under-trained model. "
              + ("A first run on a machine spends about a minute compiling the training step; torch caches it, so "
                 "running aog demo again trains all the epochs (or raise --train-seconds)." if result.compiled else
                 "The machine ran slower than 2 free cores (another job?); raise --train-seconds."), file=sys.stderr)

    # 4. streaming the new person
    torch.set_num_threads(1)  # per-frame updates are chains of tiny ops: one thread is fastest
    decoder = {"duration": durations}
    runs, pipes = {}, {}
    for name, adapt, opts in (("none", "none", {}), ("nrls", "nrls", {"block": "neuron"})):
        pipe = pipes[name] = OnlinePipeline(result.model, graph, adapt=adapt, k=5, adapt_options=opts,
                                            decoder_options=decoder)
        runs[name] = [pipe.run_episode(ep) for ep in test_eps]
    metrics = {name: whole_task_metrics(traces, graph) for name, traces in runs.items()}
    _say(f"== 4. streamed {len(test_eps)} whole-task episodes ({metrics['none']['frames']} frames) of {streamed}\n")
    _say(_table(metrics))
    timeline = outputs["timeline.png"]
    plot_timeline(runs["nrls"][0], runs["none"][0], graph, timeline, fps=pipe.fps,
                  title=f"{graph.name}: new person, NRLS-PAA k=5 (neuron blocks) vs none, episode 1 of {len(test_eps)}")
    errors = outputs["adaptation_error.png"]
    labels = {"none": "without adaptation", "nrls": "NRLS-PAA k=5"}
    plot_running_errors({labels[name]: np.concatenate([t.error_cm2 for t in traces]) for name, traces in runs.items()},
                        errors, title="trajectory error on the new person",
                        colours={"without adaptation": "tab:red", "NRLS-PAA k=5": "tab:blue"})
    # the new person's adaptation, for their next session (aog progress --adapted carries on from it)
    person = outputs["new_person.adapted.pt"]
    save_adaptation(person, pipes["nrls"].adaptor, read_header(model_path), model_file=model_path.name,
                    source=streamed, episodes=len(test_eps), frames=metrics["nrls"]["frames"], steps=5)
    summary_file = outputs["summary.json"]
    write_text(summary_file, to_json({"source": source, "metrics": metrics,
                                      "seconds": round(time.perf_counter() - started, 1)}))
    _say(f"\nwrote {timeline}, {errors}, {summary_file}")
    where = (["--synthetic", args.test_subject, "--seed", str(args.seed + 1)] if not args.data else
             ["--episodes", "DIR_OF_THEIR_NEXT_RECORDINGS"])
    next_session = shlex.join(["aog", "progress", args.task, "--model", str(model_path), *where, "--block", "neuron",
                               "--adapted", str(person)])
    _say(f"wrote {person}: where NRLS-PAA left the new person ({pipes['nrls'].adaptor.updates} updates); their next "
         f"session carries on from it:\n  {next_session}")
    _say(f"done in {time.perf_counter() - started:.0f} s")
    return 0


def _replace_dataset(folder: Path, graph, episodes) -> None:
    """Write ``episodes`` as the dataset folder ``folder``, replacing the dataset an earlier run left there.

    The new dataset is written into a fresh folder beside it, then swapped in by two renames: an
    interrupted run leaves the old dataset or the new one there (between the renames, the old one in a
    hidden ``.NAME.*.old`` folder beside it).
    """
    import shutil
    import tempfile

    from envs.dataset import open_writer
    from taskgraph.atomic import current_umask

    folder.parent.mkdir(parents=True, exist_ok=True)
    fresh = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
    os.chmod(fresh, 0o777 & ~current_umask())  # mkdtemp's 0700 would become the dataset folder's mode
    try:
        with open_writer(fresh, graph) as writer:
            for ep in episodes:
                writer.append(ep, validate=True, graph=graph)
        if folder.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".old", dir=folder.parent))
            os.replace(folder, old / folder.name)
            os.replace(fresh, folder)
            shutil.rmtree(old)
        else:
            os.replace(fresh, folder)
    finally:
        shutil.rmtree(fresh, ignore_errors=True)  # gone once swapped in


def _table(metrics: dict) -> str:
    from predictor.whole_task import early_errors

    head = f"{'adaptation':<24}{'intention':<11}{'accuracy':>9}{'MSE cm^2':>10}{'progress err':>14}{'ms/frame':>10}"
    rows = [head, "-" * len(head)]
    names = {"none": "none", "nrls": "NRLS-PAA k=5 (neuron)"}
    for name, m in metrics.items():
        for kind, label in (("raw", "raw"), ("filtered", "graph")):
            progress = f"{m['progress_mae_actions']:.2f} act" if kind == "filtered" else "-"
            rows.append(f"{names[name]:<24}{label:<11}{m['intention_accuracy'][kind]:>9.3f}{m['mse_cm2']:>10.2f}"
                        f"{progress:>14}{m['ms_per_frame']['median']:>10.2f}")
    base, adapted = metrics["none"]["mse_cm2"], metrics["nrls"]["mse_cm2"]
    rows.append(f"\nNRLS-PAA changes the trajectory MSE by {100 * (adapted / base - 1):+.1f}%; the graph decoder leaves "
                f"{metrics['nrls']['filtered_error_ratio']:.2f} of the raw intention errors.\n"
                f"Intention {early_errors(metrics['nrls'])}, with NRLS-PAA.")
    return "\n".join(rows)
