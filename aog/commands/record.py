"""aog record: check demonstrations against a task graph and append them to a dataset folder."""

from __future__ import annotations

import argparse
import sys

from . import has_control, non_negative_int, positive_int

HELP = "record demonstrations (synthetic, Kinect or CSV) into a dataset folder, checked against the task"
DESCRIPTION = (
    "Check every episode from one source against the task graph, then append the accepted ones to the\n"
    "dataset folder DIR (created if needed; an existing dataset must belong to the same task graph).\n"
    "Each file is written atomically and the manifest last, so an interrupted recording leaves a\n"
    "dataset that loads, with every episode recorded before the interruption (a kill may lose the\n"
    "last half second of a long one).\n"
    "\n"
    "sources (exactly one):\n"
    "  --synthetic            whole-task episodes from a synthetic subject (--subject, --episodes, --seed);\n"
    "                         needs TASK.layout.yaml beside the task (where its objects are)\n"
    "  --from-kinect FILE     one 'action' clip per trajectory of the public Kinect dataset (--split);\n"
    "                         WARNING: the file is a pickle, and loading a pickle can run arbitrary code:\n"
    "                         only load files you trust. This is the only pickle aog ever loads.\n"
    "  --from-csv FILE        your own recording: header t,x,y,z,label (label by name or integer; t in\n"
    "                         seconds; x,y,z in --units), optional 'episode' column to split it and\n"
    "                         'valid' column (1/0) for frames where the sensor lost the wrist; fields\n"
    "                         separated by ',', ';' or a tab (as the header is), '.' as decimal mark\n"
    "\n"
    "checks: every label is an action of the task; a 'task' episode's sequence of actions is an execution\n"
    "the graph allows and a complete one (a partial one only with --allow-partial); an 'action' episode\n"
    "holds one action; positions are finite where valid; timestamps strictly increase. A refused episode\n"
    "gets a one-line reason on stderr and the others are still recorded, unless --strict.\n"
    "\n"
    "exit status: 0 every episode recorded; 1 some episode was refused (with --strict: nothing was\n"
    "recorded); 2 invalid input (bad task, bad source file, DIR is a file or another task's dataset)."
)
EXAMPLES = [
    "aog record tasks/card_making.aog --synthetic --episodes 100 --seed 0 --out data/card",
    "aog record tasks/card_making.aog --synthetic --subject lefty --episodes 10 --out data/lefty",
    ("aog record tasks/card_making.aog --from-kinect ../shared/data/human_kinect_actorA.pkl"
     " --split train --out data/kinect"),
]


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number; got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number; got {value}")
    return value


def add_arguments(parser) -> None:
    parser.add_argument("task", metavar="TASK.aog", help="the task graph the demonstrations follow")
    parser.add_argument("--out", required=True, metavar="DIR", help="dataset folder (created, or appended to)")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--synthetic", action="store_true", help="synthesise whole-task episodes")
    source.add_argument("--from-kinect", metavar="FILE.pkl",
                        help="import the public Kinect dataset (a pickle: only trusted files; see above)")
    source.add_argument("--from-csv", metavar="FILE.csv", help="import a CSV recording (t,x,y,z,label[,episode])")
    parser.add_argument("--subject", metavar="NAME",
                        help="synthetic subject (default: the one fitted to actor A) or the CSV's subject "
                        "(default: the file's stem)")
    parser.add_argument("--episodes", type=positive_int, metavar="N", help="synthetic episodes to make (default 10)")
    parser.add_argument("--seed", type=non_negative_int, metavar="S", help="seed of the synthetic episodes (default 0)")
    parser.add_argument("--split", choices=("train", "valid", "test"),
                        help="Kinect split (default train; actor A: train, valid; actor B: test)")
    parser.add_argument("--units", choices=("m", "cm", "mm"), help="units of the CSV's x,y,z (default m)")
    parser.add_argument("--kind", choices=("task", "action"),
                        help="CSV episodes are whole executions (task, the default) or one action's clips")
    parser.add_argument("--session", metavar="NAME", help="session name of the CSV's episodes (default 0)")
    parser.add_argument("--fps", type=_positive_float, metavar="HZ",
                        help="nominal frame rate for a new dataset (default: the existing dataset's; else, for a "
                        "CSV, the rate its times give; else 20). Rows missing from a CSV's times become lost frames "
                        "when its times agree with that rate; "
                        "synthetic episodes and the public Kinect recordings are 20 Hz, and another rate is refused")
    parser.add_argument("--frame", metavar="NAME",
                        help="coordinate frame name for a new dataset (default: the existing dataset's, else "
                        "kinect_camera; 'unspecified' for CSV)")
    parser.add_argument("--allow-partial", action="store_true",
                        help="accept 'task' episodes that stop before the task is complete")
    parser.add_argument("--strict", action="store_true", help="record nothing if any episode is refused")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


_ONLY = {
    "episodes": "synthetic", "seed": "synthetic", "split": "from_kinect",
    "units": "from_csv", "kind": "from_csv", "session": "from_csv",
}


def _check_options(args) -> None:
    from envs.dataset import DatasetError, is_valid_text

    for option, source in _ONLY.items():
        if getattr(args, option) is not None and not getattr(args, source):
            flag = "--" + source.replace("_", "-")
            raise DatasetError(f"aog record: error: --{option} applies to {flag} only")
    if args.subject is not None and args.from_kinect:
        raise DatasetError("aog record: error: --subject does not apply to --from-kinect (the split names the actor)")
    for option in ("out", "subject", "session", "frame"):
        value = getattr(args, option)
        if value is not None and not is_valid_text(value):
            raise DatasetError(f"aog record: error: --{option} {value!r} is not valid Unicode text (its bytes are not "
                               "UTF-8); the dataset stores UTF-8 text")
    if has_control(args.out):  # echoed in what record prints, it would drive the terminal
        raise DatasetError(f"aog record: error: --out {args.out!r} holds a control character (an escape, a newline): "
                           "give a plain folder name")


def _synthetic(graph, args) -> list:
    from envs.dataset import DatasetError

    try:
        from envs import synthetic
    except ModuleNotFoundError as exc:
        if exc.name != "envs.synthetic":
            raise
        raise DatasetError("aog record: error: --synthetic needs envs.synthetic, which this installation lacks") from exc
    subject = args.subject or synthetic.DEFAULT_SUBJECT
    known = getattr(synthetic, "SUBJECTS", {})
    if known and subject not in known:
        raise DatasetError(f"aog record: error: unknown subject {subject!r}; known subjects: {', '.join(known)}")
    return synthetic.synthesize_episodes(
        graph, subject=subject, episodes=args.episodes or 10, seed=0 if args.seed is None else args.seed
    )


def load_source(graph, args) -> list:
    """The episodes of the chosen source, not yet checked against the graph."""
    from envs.importers import import_csv, import_kinect

    if args.synthetic:
        return _synthetic(graph, args)
    if args.from_kinect:
        return import_kinect(args.from_kinect, args.split or "train")
    return import_csv(args.from_csv, graph, units=args.units or "m", kind=args.kind or "task",
                      subject=args.subject, session=args.session or "0")


def _settings(args) -> tuple[float, str]:
    """The frame rate and coordinate frame: the flags, else the existing dataset's, else the source's default."""
    from pathlib import Path

    from envs.dataset import MANIFEST_NAME, read_manifest

    fps, frame = args.fps, args.frame
    if (fps is None or frame is None) and (Path(args.out) / MANIFEST_NAME).is_file():
        manifest = read_manifest(args.out)
        fps = manifest["fps"] if fps is None else fps
        frame = manifest["frame"] if frame is None else frame
    if fps is None and not args.from_csv:
        fps = 20.0
    return fps, (frame or ("unspecified" if args.from_csv else "kinect_camera"))  # fps None: a new CSV dataset's


#: Below this rate (Hz) a CSV's times are checked against its motion: milliseconds of a fast tracker
#: written as seconds read as 1-10 Hz, and then the wrist barely moves from frame to frame.
SLOW_HZ = 10.0
#: A wrist whose 95th-percentile speed is below this (m/s) is not working: at the true rate of a
#: millisecond log it moves 1000 times faster.
STILL_M_PER_S = 0.01


def _speed_p95(episodes, fps: float) -> float | None:
    """The 95th percentile of the wrist's speed (m/s) between consecutive valid frames at ``fps``; None without any."""
    import numpy as np

    steps = []
    for e in episodes:
        ok = e.valid[1:] & e.valid[:-1]
        steps.append(np.linalg.norm(np.diff(e.positions[:, 0], axis=0), axis=-1)[ok])
    steps = np.concatenate(steps) if steps else np.zeros(0)
    return float(np.percentile(steps, 95)) * fps if steps.size else None


def _csv_rate(episodes, fps, args) -> tuple[float, bool]:
    """The frame rate of a CSV's dataset: ``fps`` when known (with a warning where the CSV's times
    disagree), else the rate its times give; and whether the times agree with it."""
    from envs.dataset import DatasetError
    from envs.importers import csv_frame_rate
    from predictor.io import same_frame_rate  # light: no torch

    found = csv_frame_rate(episodes)
    if found is not None and found < 1.0:  # no wrist tracker is this slow
        raise DatasetError(f"{args.from_csv}: error: the CSV's frames come a median {1 / found:.4g} s apart "
                           f"({found:g} Hz): if its t column is in milliseconds, give seconds")
    # the rate said (--fps, or the dataset's own when adding to one) and the times agree: a slow sensor, as meant
    confirmed = fps is not None and found is not None and same_frame_rate(fps, found)
    if found is not None and found < SLOW_HZ and not confirmed:
        speed = _speed_p95(episodes, found)
        if speed is not None and speed < STILL_M_PER_S:  # a tracker of 1 kHz or more, its times written in ms
            raise DatasetError(
                f"{args.from_csv}: error: the CSV's times give {found:g} Hz, and at that rate the wrist would move "
                f"slower than {100 * speed:.2g} cm/s 95 % of the time, slower than any working hand: if its t column "
                f"is in milliseconds, give seconds; if {found:g} Hz is right, confirm it with --fps {found:g}")
    if fps is None:
        if found is None:  # one frame per episode: nothing to tell the rate from
            return 20.0, True
        if found != 20.0:  # the rate every other source has: no news
            print(f"note: the CSV's times give {found:g} Hz (from their median frame interval): recording at that "
                  "rate (pass --fps to say otherwise)", file=sys.stderr)
        return found, True
    if found is not None and abs(fps / found - 1.0) > 0.1:
        where = "--fps" if args.fps is not None else f"the dataset {args.out}"
        print(f"aog record: warning: the CSV's median frame interval {1 / found:.4g} s does not match {fps:g} Hz "
              f"({where}): record it into a new dataset (whose rate its times give), or resample it to {fps:g} Hz",
              file=sys.stderr)
        return fps, False
    return fps, True


def run(args) -> int:
    import numpy as np
    from tqdm import tqdm

    import taskgraph as tg
    from envs.dataset import DatasetError, EpisodeRejected, episode_seconds, open_writer, validate_episode
    from envs.importers import MAX_FILL_SECONDS, fill_gaps
    from taskgraph.errors import printable

    _check_options(args)
    graph = tg.load(args.task)
    fps, frame = _settings(args)
    if not args.from_csv:  # synthetic subjects and the public recordings have one known rate
        from envs.importers import KINECT_FPS
        from envs.synthetic import FPS as SYNTHETIC_FPS
        from predictor.io import same_frame_rate

        rate, what = (SYNTHETIC_FPS, "synthetic episodes are made") if args.synthetic else (
            KINECT_FPS, "the public Kinect recordings were made")
        if not same_frame_rate(fps, rate):
            where = "--fps" if args.fps is not None else f"the dataset {args.out}"
            raise DatasetError(f"aog record: error: {where} says {fps:g} Hz, but {what} at {rate:g} Hz: a model "
                               f"trained on them would be told the wrong rate")
    # refuses a bad DIR before any work; writes nothing (a new CSV dataset's rate comes from the CSV)
    writer = open_writer(args.out, graph, fps=fps if fps is not None else 20.0, frame=frame)
    episodes = load_source(graph, args)
    added_to: dict[int, int] = {}  # id(episode) -> lost frames added where the CSV's times skip some
    if args.from_csv and episodes:
        fps, timed = _csv_rate(episodes, fps, args)
        if writer.header["fps"] != fps:
            writer = open_writer(args.out, graph, fps=fps, frame=frame)
        filled = [fill_gaps(e, fps) if timed else (e, 0, 0) for e in episodes]  # times at another rate: as they are
        episodes = [e for e, _, _ in filled]
        added_to = {id(e): n for e, n, _ in filled}
        long_gaps = sum(g for _, _, g in filled)
        if long_gaps:
            print(f"aog record: warning: {long_gaps} gap{'s' if long_gaps != 1 else ''} of more than "
                  f"{MAX_FILL_SECONDS:g} s in the CSV's times {'are' if long_gaps != 1 else 'is'} left as "
                  "recorded: the frames on each side follow each other; split the episode there", file=sys.stderr)
        reach = np.concatenate([np.linalg.norm(e.positions[e.valid], axis=-1).ravel() for e in episodes])
        if reach.size and np.median(reach) > 10.0:  # further than a room: likely cm or mm read as m
            print(f"aog record: warning: the wrist's median distance from the origin is {np.median(reach):.4g} m; if the "
                  "file is in cm or mm, pass --units cm or --units mm", file=sys.stderr)
    fps = writer.header["fps"]  # the dataset's rate, however it was found
    accepted, refused = [], 0
    for number, episode in enumerate(episodes):
        try:
            validate_episode(graph, episode, allow_partial=args.allow_partial)
        except EpisodeRejected as exc:
            refused += 1
            print(printable(f"refused episode {number} ({episode.source or 'no source'}): {exc.reason}"), file=sys.stderr)
        else:
            accepted.append(episode)
    if refused and args.strict:
        print(f"refused {refused} of {len(episodes)} episodes; --strict: nothing recorded into {args.out}")
        return 1
    repeats = sum(writer.holds(e) for e in accepted)
    if repeats:
        print(f"aog record: warning: {repeats} of the {len(accepted)} episodes are byte for byte ones that {args.out} "
              "already holds (recorded twice? a synthetic recording with the same --seed repeats itself); "
              "recording them anyway", file=sys.stderr)
    if accepted:
        bar = tqdm(total=len(accepted), unit="episode", desc="recording", file=sys.stderr,
                   disable=args.quiet or not sys.stderr.isatty())
        with writer, bar:
            for episode in accepted:
                writer.append(episode)
                bar.update(1)
    frames = sum(e.frames for e in accepted)
    added = sum(added_to.get(id(e), 0) for e in accepted)
    if added:
        print(f"note: {added} frames missing from the CSV's times (gaps of more than 1.5 frames) are recorded as "
              "lost frames", file=sys.stderr)
    invalid = [int((~e.valid).sum()) - added_to.get(id(e), 0) for e in accepted]  # those the source marked
    if sum(invalid):
        what = "are marked invalid by the CSV's 'valid' column" if args.from_csv else (
            "hold no finite position and are marked invalid")
        episodes_with = sum(n > 0 for n in invalid)
        print(f"note: {sum(invalid)} of {frames} frames, in {episodes_with} episode{'' if episodes_with == 1 else 's'}, "
              f"{what}", file=sys.stderr)
    at_origin = sum(int((e.valid & ~e.positions[:, 0].any(-1)).sum()) for e in accepted)
    if at_origin:  # what trackers send for a joint they do not see
        print(f"note: {at_origin} frames marked valid are at exactly (0, 0, 0); training, evaluation and the "
              "online pipeline count them as lost", file=sys.stderr)
    seconds = sum(episode_seconds(e, fps) for e in accepted)  # as 'aog demos' counts them: T frames last T / fps
    refusal = f"; refused {refused} (reasons above)" if refused else ""
    if not accepted:
        print(f"recorded 0 of {len(episodes)} episodes: nothing written to {args.out}{refusal}")
    else:
        print(f"recorded {len(accepted)} of {len(episodes)} episodes ({frames} frames, {seconds:.1f} s) into "
              f"{args.out}, which now holds {len(writer.entries)} episode{'' if len(writer.entries) == 1 else 's'}"
              f"{refusal}")
    return 1 if refused else 0
