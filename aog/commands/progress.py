"""aog progress: task progress from predicted intentions, on whole-task streams."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from . import check_adaptation, check_distinct, check_start, non_negative_int, output_file, positive_int

STAGED = True  # its outputs are renamed into place together when it ends, or none is (taskgraph.atomic.staged)
HELP = "stream whole-task episodes through predictor, adaptor and graph decoder; report progress"
DESCRIPTION = (
    "Stream whole-task episodes (a synthetic subject, or a dataset folder whose action clips are chained\n"
    "in orders the graph allows) through the online pipeline: prediction, NRLS-PAA adaptation, graph\n"
    "decoding of the intention, progress tracking. Prints per-frame intention accuracy raw / masked /\n"
    "filtered, progress error (in actions), switch latency, trajectory MSE and ms per frame, and saves a\n"
    "timeline plot (true vs decoded action, progress vs truth, trajectory error with and without adaptation)."
)
EXAMPLES = [
    "aog progress tasks/card_making.aog --model card.pt --synthetic lefty --live",
    "aog progress tasks/card_making.aog --model card.pt --episodes data/lefty --json progress.json",
    ("aog progress tasks/card_making.aog --model card.pt --synthetic lefty --adapted lefty.pt"
     " --save-adapted lefty.pt"),
]

#: GraphDecoder options that ``--decoder KEY=VALUE`` may set (phases is a whole number, the rest numbers).
DECODER_KEYS = ("weight", "decision_weight", "escape", "floor", "phases")


def decoder_option(text: str) -> tuple[str, float | int]:
    """``"weight=0.1"`` -> ``("weight", 0.1)``; argparse turns the error into exit 2 with a usage line."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or key not in DECODER_KEYS:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE with KEY one of {', '.join(DECODER_KEYS)}; got {text!r}")
    try:
        return key, (int(value) if key == "phases" else float(value))
    except ValueError:
        kind = "a whole number" if key == "phases" else "a number"
        raise argparse.ArgumentTypeError(f"{key} must be {kind}; got {value!r}") from None


def playback_speed(text: str) -> float:
    """--speed: a number >= 0."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value >= 0:  # NaN too
        raise argparse.ArgumentTypeError(f"expected a number >= 0 (0 = as fast as possible); got {text!r}")
    return value


def add_arguments(parser) -> None:
    parser.add_argument("task", metavar="TASK.aog", help="the task file")
    parser.add_argument("--model", required=True, help="a model trained for this task (aog train)")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--episodes", metavar="DIR",
                        help="a dataset folder (never a subject): task episodes as they are, action clips chained (each moved to "
                        "start where the previous ended; a model of single clips that all start at rest, like "
                        "the public data, reads them poorly: train it with 'aog train --chain N'; executions "
                        "that need an action without clips are left out, and a note says so)")
    source.add_argument("--synthetic", metavar="SUBJECT", help="a synthetic subject (see aog record --help; never a folder)")
    parser.add_argument("--chain", type=positive_int, default=10, metavar="N",
                        help="episodes to chain from action clips, or to synthesise (default 10)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="seed of the executions and clips (default 0)")
    parser.add_argument("--off-graph", action="store_true",
                        help="insert one action the graph does not allow into each episode (measures recovery)")
    parser.add_argument("--adapt", default="nrls", choices=["nrls", "rls", "sgd", "adam", "none"],
                        help="online adaptation (default nrls)")
    parser.add_argument("--steps", type=positive_int, default=5, metavar="K",
                        help="k-step adaptation, at most the model's horizon (default 5; unused with --adapt none)")
    parser.add_argument("--block", default=None, choices=["dense", "tensor", "neuron", "unit", "gate"],
                        help="NRLS-PAA covariance blocks (default neuron: real time)")
    parser.add_argument("--params", default=None, metavar="PATTERN",
                        help="weights adapted by nrls, sgd and adam (default encoder.weight_hh)")
    parser.add_argument("--adapted", metavar="FILE",
                        help="a person's adapted weights (written by --save-adapted from the same --model): the "
                        "stream carries on where the one that wrote FILE left the adaptor (its last weights and "
                        "NRLS-PAA's P) when this run adapts the same way (method, --block, --params), else starts "
                        "from FILE's mean weights with a fresh P; the run without adaptation still uses the "
                        "trained weights")
    parser.add_argument("--fresh-state", action="store_true",
                        help="with --adapted: start from FILE's mean weights with a fresh adaptor state even "
                        "where the stream could carry on")
    parser.add_argument("--save-adapted", metavar="OUT", type=output_file,
                        help="write the weights adapted over the stream to OUT at the end, each as its mean over the "
                        "stream's updates (and those of the sessions it carried on from), and where the stream left "
                        "the adaptor, for a later --adapted (3.3 MB with neuron blocks, mostly P; may be the "
                        "--adapted file, which is then replaced atomically)")
    parser.add_argument("--intention", default="trained", choices=["trained", "adapted"],
                        help="intention from the trained weights (default; adaptation fits the trajectory only) "
                        "or from the adapted ones, as in the paper")
    parser.add_argument("--decoder", type=decoder_option, action="append", default=[], metavar="KEY=VALUE",
                        help="a graph-decoder setting, repeatable: weight (exponent of the classifier's probabilities "
                        "in the filter, default 0.3), decision_weight (default 2), escape (default 1e-5), floor "
                        "(default 1e-6), phases (default 8). A lower weight trusts the graph more against runs of "
                        "wrong frames. Measured with a model's recorded durations on 4 new synthetic people, weight=0.1 "
                        "floor=1e-3 raised the filtered accuracy by up to 2.4 points and cut the progress error for 3 "
                        "of them (0.37 -> 0.11 actions at best) but raised it for the fastest (0.13 -> 0.31); without "
                        "durations, or with actions much shorter than recorded, it loses actions from the done set")
    parser.add_argument("--repeat", action="store_true",
                        help="play the episodes as one stream, the person doing the task again and again with no "
                        "reset between (the pipeline's repeat=True: a new execution starts when the last action of "
                        "a complete one ends); the report adds the executions the decoder counted")
    parser.add_argument("--live", action="store_true", help="a terminal view that updates as the stream plays")
    parser.add_argument("--speed", type=playback_speed, default=None,
                        help="with --live: playback speed, 1 = the recording's frame rate (the default on a terminal), "
                        "0 = as fast as possible (the default when stdout is not a terminal: then only each "
                        "episode's last frame is printed)")
    parser.add_argument("--json", metavar="OUT", type=output_file,
                        help="write the figures as JSON ('-': stdout, the report then going to stderr)")
    parser.add_argument("--plot", metavar="OUT.png", type=output_file,
                        help="timeline plot (default: progress_timeline.png beside --json, "
                        "else in the current folder)")
    parser.add_argument("--no-baseline", action="store_true",
                        help="skip the run without adaptation (the plot then shows one error curve)")


def run(args) -> int:
    import numpy as np
    import torch

    import taskgraph as tg
    from envs.chain import left_out_note, task_episodes
    from envs.dataset import read_manifest
    from envs.synthetic import FPS as SYNTHETIC_FPS
    from envs.synthetic import SUBJECTS
    from predictor.adapt import AdaptorError, StateLayoutError
    from predictor.errors import ConfigError, ModelFileError
    from predictor.evaluate import to_json
    from predictor.io import check_frame_rate, load_model, read_adaptation, save_adaptation
    from predictor.online import OnlinePipeline
    from predictor.whole_task import whole_task_metrics
    from taskgraph.atomic import check_output, write_text
    from taskgraph.draw import SUFFIXES

    adapting = args.adapt != "none"
    if args.live and args.json == "-":
        raise ConfigError("aog progress: error: --live draws on stdout, where --json - would write the JSON; "
                          "give --json a file")
    if args.params is not None and args.adapt not in ("nrls", "sgd", "adam"):
        raise ConfigError(f"aog progress: error: --params applies to nrls, sgd and adam (rls adapts the last "
                          f"linear layer); got --adapt {args.adapt}")
    if args.synthetic is not None and args.synthetic not in SUBJECTS:
        raise ConfigError(f"aog progress: error: --synthetic: unknown subject {args.synthetic!r}; choose one of "
                          f"{', '.join(SUBJECTS)} (a dataset folder goes with --episodes)")
    notes = []
    if args.block is not None and args.adapt != "nrls":
        notes.append("--block applies only with --adapt nrls")
    if args.speed is not None and not args.live:
        notes.append("--speed applies only with --live")
    if args.fresh_state and not (args.adapted and adapting):
        notes.append("--fresh-state applies only with --adapted and an adaptation method")
    for note in notes:
        print(f"aog progress: warning: {note}; ignored", file=sys.stderr)
    plot = args.plot or str(Path(args.json).with_name("progress_timeline.png") if args.json else "progress_timeline.png")
    if Path(plot).suffix.lower() not in ("", *SUFFIXES):
        raise ConfigError(f"aog progress: error: --plot: the timeline is written as {', '.join(SUFFIXES)} (or PNG "
                          f"without a suffix); got {plot!r}")
    inputs = (args.task, args.model, args.episodes, args.adapted)
    for out in (plot, None if args.json == "-" else args.json):  # before any work, not after the stream
        if out:
            check_output(out, inputs)
    check_distinct("progress", [("--plot" if args.plot else "the timeline (--plot's default)", plot),
                                ("--json", None if args.json == "-" else args.json),
                                ("--save-adapted", args.save_adapted)])
    if args.save_adapted:  # replacing the --adapted file is the point: the person's weights, updated
        check_output(args.save_adapted, inputs[:3])
        if args.adapt == "none" and not args.adapted:
            raise ConfigError("aog progress: error: --save-adapted with --adapt none: nothing is adapted; choose "
                              "an adaptation method")
    torch.set_num_threads(1)  # a per-frame update is a chain of tiny ops: one thread is fastest
    graph = tg.load(args.task)
    model, header = load_model(args.model, graph)
    if model.config.mode == "trajectory":
        raise ConfigError(f"{args.model}: error: a trajectory-only model (mode trajectory) has no intention "
                          "classifier, so it gives no intentions to decode: train a multi-task (or intention) model")
    check_adaptation("progress", model, [args.steps] if adapting else [], args.params)
    start = state = None
    if args.adapted:
        start, _, state = read_adaptation(args.adapted, header, args.model)
        check_start(args.adapted, model, start)  # refused here, named by its file, rather than inside the pipeline
    if not adapting or args.fresh_state:
        state = None
    elif args.adapted and state is None:
        print(f"aog progress: note: {args.adapted} holds no adaptor state (written with state=False, or before "
              "aog-hrc kept one): starting from its mean weights with a fresh adaptor state", file=sys.stderr)
    source = args.episodes if args.episodes is not None else args.synthetic
    source_fps = read_manifest(args.episodes)["fps"] if args.episodes is not None else SYNTHETIC_FPS
    check_frame_rate(header, source_fps, args.episodes if args.episodes is not None else
                     f"synthetic subject {args.synthetic!r}", args.model)
    episodes = task_episodes(graph, source, count=args.chain, seed=args.seed, off_graph=args.off_graph,
                             dataset=args.episodes is not None)
    if (note := left_out_note(episodes, args.episodes)) is not None:
        print(f"aog progress: {note}", file=sys.stderr)
    frames = header.get("action_frames")
    decoder_options = {"duration": frames} if frames else {}
    if frames:
        values = np.asarray(frames)
        if (values.dtype.kind not in "iuf" or values.shape != (len(graph.actions),)
                or not np.all(np.isfinite(values) & (values > 0))):
            raise ModelFileError(f"{args.model}: error: the header's action_frames (the decoder's durations) must "
                                 f"be {len(graph.actions)} numbers of frames > 0; got {frames!r:.80}")
    decoder_options.update(dict(args.decoder))
    adapt_options = {}
    if args.adapt == "nrls":
        adapt_options["block"] = args.block or "neuron"
    if args.params is not None:
        adapt_options["params"] = args.params
    speed = args.speed if args.speed is not None else (1.0 if sys.stdout.isatty() else 0.0)

    def pipeline(adapt, options):
        try:
            return OnlinePipeline(model, graph, adapt=adapt, k=args.steps if adapt != "none" else 1,
                                  adapt_options=options,
                                  decoder_options=decoder_options, intention=args.intention, repeat=args.repeat,
                                  fps=header.get("fps") or source_fps)  # a model without a rate: the stream's
        except tg.TaskGraphError as exc:  # the decoder refuses the task's size or a --decoder value
            raise ConfigError(f"aog progress: error: the graph decoder of {args.task}: {exc}") from None

    def stream(adapt, live, start=None, state=None):
        options = adapt_options if adapt != "none" else {}
        pipe = None
        if state is not None:
            try:
                pipe = pipeline(adapt, {**options, "resume": state})
            except StateLayoutError as exc:  # adapted another way: its weights alone still help
                print(f"aog progress: note: {args.adapted}: {exc}; starting from its mean weights with a fresh "
                      "adaptor state", file=sys.stderr)
            except AdaptorError as exc:  # a state that cannot be: the file, not this run, is wrong
                raise ConfigError(f"{args.adapted}: error: {exc}") from None
        resumed = pipe is not None
        if pipe is None:
            pipe = pipeline(adapt, options if start is None else {**options, "start": start})
        if live:
            return _live(pipe, episodes, graph, speed, args.repeat), pipe, resumed
        return [pipe.run_episode(ep, reset=not (args.repeat and i)) for i, ep in
                enumerate(_bar(episodes, f"adapt={adapt}"))], pipe, resumed

    traces, pipe, resumed = stream(args.adapt, args.live, start, state)
    result = whole_task_metrics(traces, graph)
    if args.repeat:  # one stream: the executions the decoder counted, against those left behind
        result["executions_counted"] = pipe.executions
        result["executions_left"] = len(episodes) - 1
    if model.config.mode == "intention":  # no trajectory head: its "path" is no prediction to score
        result["mse_cm2"] = None
    if args.off_graph and not any(t.meta.get("off_graph") for t in traces):
        print("aog progress: warning: --off-graph inserted nothing: it goes into chained action clips and synthetic "
              "episodes, and a dataset's task episodes stream as they were recorded", file=sys.stderr)
    result.update({"task": graph.name, "model": str(args.model), "source": source,
                   "adapt": args.adapt, "steps": args.steps if adapting else None,
                   "block": adapt_options.get("block"),
                   "intention_from": args.intention, "decoder": dict(args.decoder), "repeat": args.repeat,
                   "fps": pipe.fps, "horizon_frames": model.config.horizon,
                   "horizon_s": model.config.horizon / pipe.fps,  # what the frames mean in time
                   "adapted_from": args.adapted, "resumed": resumed,
                   "updates": pipe.adaptor.updates, "skipped": pipe.adaptor.skipped})
    baseline = None
    if adapting and not args.no_baseline:
        baseline, _, _ = stream("none", False)
        base = whole_task_metrics(baseline, graph)
        if model.config.mode == "intention":
            base["mse_cm2"] = None
        result["without_adaptation"] = {k: base[k] for k in ("intention_accuracy", "mse_cm2", "progress_mae_actions")}
    report = sys.stderr if args.json == "-" else sys.stdout  # stdout then holds the JSON alone
    print(_report(result), file=report)
    if args.save_adapted:
        if not pipe.adaptor.updates:
            print(f"aog progress: warning: no update was accepted over the stream: {args.save_adapted} holds the "
                  f"weights it started from", file=sys.stderr)
        size = save_adaptation(args.save_adapted, pipe.adaptor, header, model_file=Path(args.model).name,
                               source=source, episodes=len(episodes), frames=result["frames"],
                               steps=args.steps if adapting else None,
                               adapted_from=args.adapted and Path(args.adapted).name)
        print(f"wrote {args.save_adapted} (the adapted {', '.join(sorted(pipe.adaptor.changed))}, "
              f"{pipe.adaptor.updates} updates{'' if pipe.adaptor.is_static else ', and where the stream left the adaptor'}"
              f": {size / 1e6:.1f} MB)", file=report)
    shown = f", episode 1 of {len(traces)}" if len(traces) > 1 else ""
    plot_timeline(traces[0], baseline[0] if baseline else None, graph, plot,
                  title=f"{graph.name}: {result['source']}{shown}", fps=pipe.fps)
    print(f"wrote {plot}", file=report)
    if args.json == "-":
        sys.stdout.write(to_json(result))
    elif args.json:
        write_text(args.json, to_json(result))
        print(f"wrote {args.json}")
    return 0


def _bar(items, desc):
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit="episode", file=sys.stderr, disable=not sys.stderr.isatty(), leave=False)


def _report(r: dict) -> str:
    from predictor.whole_task import early_errors

    acc, q = r["intention_accuracy"], r["intention_accuracy_first_quarter"]
    lat = r["switch_latency_by_output"]
    lines = [
        f"{r['episodes']} episode{'' if r['episodes'] == 1 else 's'}, {r['frames']} frames at {r['fps']:g} Hz "
        f"({r['frames_scored']} with a prediction, where intentions are scored), adaptation {r['adapt']}"
        + (f" (k={r['steps']}, {r['block']} blocks)" if r["adapt"] == "nrls" else "")
        + (f", {'carrying on from' if r.get('resumed') else 'starting from the adapted weights in'} "
           f"{r['adapted_from']}" if r.get("adapted_from") else ""),
        f"{'intention':<12}{'accuracy':>10}{'1st quarter':>13}{'switch latency':>16}",
    ]

    def shown(value, spec: str, unit: str = "") -> str:
        return "-" if value is None else f"{value:{spec}}{unit}"

    for kind in ("raw", "masked", "filtered"):
        lines.append(f"{kind:<12}{shown(acc[kind], '.3f'):>10}{shown(q[kind], '.3f'):>13}"
                     f"{shown(lat[kind], '.1f', ' fr'):>16}")
    ratio = r["filtered_error_ratio"]
    lines.append(f"filtered errors / raw errors: {'-' if ratio is None else f'{ratio:.2f}'}")
    lines.append(early_errors(r))
    lines.append(f"progress error: {r['progress_mae_actions']:.2f} actions (mean absolute)")
    if r.get("executions_counted") is not None:
        lines.append(f"one stream (--repeat): the decoder counted {r['executions_counted']} executions completed and "
                     f"left, of {r['executions_left']}")
    if r.get("recovery_frames") is not None:
        lines.append(f"recovery after an off-graph action: {r['recovery_frames']:.1f} frames")
    mse = "-" if r["mse_cm2"] is None else f"{r['mse_cm2']:.2f} cm^2"
    base = r.get("without_adaptation")
    if base and base["mse_cm2"] is not None and r["mse_cm2"] is not None:
        mse += f" (without adaptation {base['mse_cm2']:.2f}, {100 * (r['mse_cm2'] / base['mse_cm2'] - 1):+.1f}%)"
    lines.append(f"trajectory MSE ({r['horizon_frames']} frames ahead: {r['horizon_s']:.3g} s): {mse}")
    ms = r["ms_per_frame"]
    lines.append(f"time per frame: median {ms['median']:.2f} ms, p90 {ms['p90']:.2f} ms")
    return "\n".join(lines)


def _live(pipe, episodes, graph, speed, repeat=False):
    """Stream with a rich terminal view: actions raw/decoded/true, progress, subtasks, recent error.

    When stdout is not a terminal nothing is redrawn: each episode's last frame is printed once.
    """
    import contextlib

    import numpy as np
    from rich.console import Console, Group
    from rich.live import Live
    from rich.progress_bar import ProgressBar
    from rich.table import Table
    from rich.text import Text

    from taskgraph.errors import printable  # rich drops a few control codes, not ESC

    errors: list[float] = []
    traces = []
    frame_time = 0.0 if speed <= 0 else 1.0 / (pipe.fps * speed)  # the model's rate: the recording's
    clock = {"due": time.perf_counter()}

    def view(ep_i, t, out, ep):
        truth = graph.resolve(int(ep.labels[t]))
        table = Table.grid(padding=(0, 2))
        table.add_row("episode", f"{ep_i + 1}/{len(episodes)}  frame {t + 1}/{ep.frames}  ({printable(str(ep.subject))})")
        table.add_row("true action", truth)
        raw = graph.actions[out.raw_intention]
        table.add_row("raw", Text(raw, style="green" if raw == truth else "red"))
        dec = graph.actions[out.intention]
        table.add_row("decoded", Text(dec, style="bold green" if dec == truth else "bold red"))
        subtasks = set(pipe.tracker.subtasks_satisfied())
        checklist = "  ".join(f"[{'x' if s in subtasks else ' '}] {graph.node(s).description or s}"
                              for s in graph.subtasks)
        table.add_row("subtasks", Text(checklist))  # Text: "[x]" is not markup
        recent = np.mean(errors[-20:]) if errors else float("nan")
        table.add_row("recent error", f"{recent:.2f} cm^2 (last 20 scored predictions)")
        return Group(table, Text(f"progress {100 * out.progress:5.1f}% (counting the current action: "
                                 f"{100 * out.progress_with_current:5.1f}%)"),
                     ProgressBar(total=1.0, completed=out.progress, width=50))

    class PipeConsole(Console):
        def on_broken_pipe(self) -> None:  # rich exits with 1: let aog report a closed pipe (141)
            self.quiet = True
            raise BrokenPipeError

    console = PipeConsole()
    # a pipe or a file gets no redraws (Live would glue its last frame to the next line)
    live = Live(console=console, refresh_per_second=10, transient=False) if console.is_terminal else None
    with live if live is not None else contextlib.nullcontext():
        for ep_i, ep in enumerate(episodes):
            last = []

            def on_frame(out, t, ep_i=ep_i, ep=ep, last=last):
                if out.error_cm2 is not None:
                    errors.append(out.error_cm2)
                if live is not None and (t % 2 == 0 or t == ep.frames - 1):
                    live.update(view(ep_i, t, out, ep))
                last[:] = [out]
                if frame_time:  # the next frame is due one frame time after this one was: compute time included
                    clock["due"] = max(clock["due"] + frame_time, time.perf_counter() - frame_time)
                    time.sleep(max(0.0, clock["due"] - time.perf_counter()))

            traces.append(pipe.run_episode(ep, on_frame=on_frame, reset=not (repeat and ep_i)))
            if live is None and last:
                console.print(view(ep_i, ep.frames - 1, last[0], ep))
                console.line()  # the bar ends without a newline (on a terminal, Live adds it)
    return traces


def moving_mean(err, width: int = 15):
    """At each scored (finite) frame, the mean over the scored frames within ``width // 2`` frames
    either side; NaN elsewhere. Unscored frames and the ends are left out, not counted as zero."""
    import numpy as np

    ok = np.isfinite(err)
    half = width // 2
    sums = np.concatenate([[0.0], np.cumsum(np.where(ok, err, 0.0))])  # (T+1,) prefix sums
    counts = np.concatenate([[0], np.cumsum(ok)])
    lo = np.maximum(np.arange(len(err)) - half, 0)
    hi = np.minimum(np.arange(len(err)) + half + 1, len(err))
    return np.where(ok, (sums[hi] - sums[lo]) / np.maximum(counts[hi] - counts[lo], 1), np.nan)


def plot_timeline(trace, baseline, graph, path, title="", fps: float = 20.0) -> None:
    """True vs decoded (and raw, where it predicted) action over time, progress vs truth, and the
    trajectory error (a moving average of the scored frames over 15 frames)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from taskgraph.atomic import save_figure

    frames = np.arange(len(trace.truth))
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True, gridspec_kw={"height_ratios": [3, 1.5, 1.5]})
    ax = axes[0]
    ax.plot(frames, trace.truth, color="black", lw=3, alpha=0.35, label="true", drawstyle="steps-post")
    scored = trace.scored()
    ax.plot(frames[scored], trace.raw[scored], ".", color="tab:orange", ms=2.5, label="raw classifier")
    ax.plot(frames, trace.filtered, color="tab:blue", lw=1.3, label="decoded (graph filter)", drawstyle="steps-post")
    ax.set_yticks(range(len(graph.actions)), [f"{i} {a}" for i, a in enumerate(graph.actions)], fontsize=7)
    ax.set_ylabel("action")
    ax.legend(loc="upper left", fontsize=8, ncol=3)
    ax.set_title(title)
    ax = axes[1]
    ax.plot(frames, trace.true_progress, color="black", lw=2, alpha=0.4, label="true", drawstyle="steps-post")
    ax.plot(frames, trace.progress, color="tab:green", lw=1.3, label="expected (decoder)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_ylabel("progress")
    ax.legend(loc="upper left", fontsize=8)
    ax = axes[2]

    if baseline is not None:
        ax.plot(frames, moving_mean(baseline.error_cm2), color="tab:red", lw=1.2, label="without adaptation")
    ax.plot(frames, moving_mean(trace.error_cm2), color="tab:blue", lw=1.2,
            label="with adaptation" if baseline is not None else "trajectory error")
    ax.set_ylabel("error (cm$^2$)")
    ax.set_xlabel(f"frame ({fps:g} Hz)")
    ax.set_yscale("log")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
