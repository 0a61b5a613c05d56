"""aog demos: summarise a dataset folder and draw its trajectories."""

from __future__ import annotations

import json

from . import output_file

HELP = "summarise a demonstration dataset (subjects, actions, durations) and plot its trajectories"
DESCRIPTION = (
    "Load the dataset folder DIR and print its episodes per subject and per action, with each action's\n"
    "duration (frames and seconds: mean, min and max over its segments). With --task the dataset must\n"
    "belong to that task graph (same hash) and every episode is checked against it again. --plot draws the\n"
    "first joint's trajectories in 3D and in the x-y and x-z planes, coloured by action."
)
EXAMPLES = [
    "aog demos data/kinect",
    "aog demos data/card --task tasks/card_making.aog --plot card_demos.png",
    "aog demos data/kinect --json",
]


def add_arguments(parser) -> None:
    parser.add_argument("dataset", metavar="DIR", help="dataset folder (holds dataset.yaml)")
    parser.add_argument("--task", metavar="TASK.aog", help="check the dataset against this task graph")
    parser.add_argument("--plot", metavar="OUT.png", type=output_file,
                        help="draw the trajectories coloured by action (.png/.svg/.pdf)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def _triple(stats: dict, fmt: str) -> str:
    if stats["mean"] is None:
        return "-"
    return f"{stats['mean']:{fmt}} / {stats['min']:{fmt}} / {stats['max']:{fmt}}"


def render_summary(info: dict) -> str:
    lines = [
        (f"dataset {info['path']}: task {info['task']!r}, {info['episodes']} episodes, {info['frames']} frames, "
         f"{info['seconds']:.1f} s at {info['fps']:g} Hz"),
        f"  graph {info['graph_hash']}",
        f"  units {info['units']}, frame {info['frame']}, joints {', '.join(info['joints'])}",
        "",
        f"{'subject':<16} {'episodes':>8} {'frames':>8} {'seconds':>9}  kinds",
    ]
    for name, s in info["subjects"].items():
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(s["kinds"].items()))
        lines.append(f"{name:<16} {s['episodes']:>8} {s['frames']:>8} {s['seconds']:>9.1f}  {kinds}")
    lines += ["", (f"{'label':>5} {'action':<22} {'episodes':>8} {'segments':>8}  "
                   f"{'frames mean / min / max':<24} seconds mean / min / max")]
    for a in info["actions"]:
        lines.append(f"{a['label']:>5} {a['action']:<22} {a['episodes']:>8} {a['segments']:>8}  "
                     f"{_triple(a['frames'], '.1f'):<24} {_triple(a['seconds'], '.2f')}")
    if "invalid" in info:
        bad = info["invalid"]
        lines.append("")
        lines.append(f"checked against the task: {info['episodes'] - len(bad)} of {info['episodes']} episodes valid")
        lines += [f"  episode {b['episode']} ({b['source']}): {b['reason']}" for b in bad]
    return "\n".join(lines)


def plot_dataset(dataset, path, *, joint: int = 0) -> None:
    """Draw every episode's trajectory of ``joint``, coloured by action, into ``path`` (atomically).

    Three panels: a 3D view and the x-y and x-z projections, equal scales, metres. Each label
    segment is drawn in its action's colour; frames marked invalid break the line.
    """

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.collections import LineCollection
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    from taskgraph.atomic import save_figure

    names = {v: k for k, v in dataset.labels.items()}
    order = sorted(names)
    cmap = plt.get_cmap("tab20")
    palette = [cmap(i) for i in range(0, 20, 2)] + [cmap(i) for i in range(1, 20, 2)]  # strong colours first
    colour = {label: palette[i % len(palette)] for i, label in enumerate(order)}
    pieces: dict[int, list[np.ndarray]] = {}
    for episode in dataset.episodes:
        xyz = episode.positions[:, joint, :].astype(np.float64)  # (T, 3)
        for label, start, stop in episode.segments():
            stop = min(stop + 1, episode.frames)  # join each segment to the next one's first point
            ok = episode.valid[start:stop]
            runs = np.split(np.arange(start, stop), np.flatnonzero(np.diff(ok.astype(np.int8))) + 1)
            for run in runs:
                if run.size >= 2 and episode.valid[run[0]]:
                    pieces.setdefault(label, []).append(xyz[run])
    fig = plt.figure(figsize=(16, 5), constrained_layout=True)
    fig.get_layout_engine().set(wspace=0.08)  # room between the 3D panel's y label and the x-y panel's
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    axy = fig.add_subplot(1, 3, 2)
    axz = fig.add_subplot(1, 3, 3)
    everything = np.concatenate([p for ps in pieces.values() for p in ps]) if pieces else np.zeros((1, 3))
    handles = {}
    for label in sorted(pieces, key=lambda k: -len(pieces[k])):  # the most frequent action drawn first, beneath
        segs = pieces[label]
        style = {"colors": [colour.get(label, "grey")], "linewidths": 0.8, "alpha": 0.7}
        ax3.add_collection3d(Line3DCollection([s[:, [0, 2, 1]] for s in segs], **style))  # y (up) vertical
        axy.add_collection(LineCollection([s[:, [0, 1]] for s in segs], **style))
        axz.add_collection(LineCollection([s[:, [0, 2]] for s in segs], **style))
        text = f"{label} {names.get(label, '?')}"
        handles[label] = plt.Line2D([], [], color=colour.get(label, "grey"), lw=2, label=text)
    low, high = everything.min(axis=0), everything.max(axis=0)
    centre, half = (low + high) / 2, max(float((high - low).max()) / 2, 1e-3) * 1.05
    for setter, i in ((ax3.set_xlim, 0), (ax3.set_ylim, 2), (ax3.set_zlim, 1)):
        setter(centre[i] - half, centre[i] + half)
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("z (m)")
    ax3.set_zlabel("y (m)")
    ax3.tick_params(labelsize=7)
    ax3.set_title("3D (y vertical)")
    for ax, (i, j), title in ((axy, (0, 1), "x-y"), (axz, (0, 2), "x-z")):
        ax.autoscale_view()
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(f"{'xyz'[i]} (m)")
        ax.set_ylabel(f"{'xyz'[j]} (m)")
        ax.set_title(f"{title} projection")
        ax.grid(alpha=0.3)
    joint_name = dataset.joints[joint] if joint < len(dataset.joints) else f"joint {joint}"
    fig.suptitle(f"{dataset.task}: {len(dataset)} episodes, {joint_name} ({dataset.manifest['frame']} frame)")
    if handles:
        # 24 entries to a column: a task of many actions would run the legend off the figure
        fig.legend(handles=[handles[k] for k in sorted(handles)], loc="outside right center", title="action",
                   fontsize=8, ncols=-(-len(handles) // 24))
    save_figure(fig, path, dpi=120)


def run(args) -> int:
    from pathlib import Path

    import taskgraph as tg
    from envs.dataset import DatasetError, EpisodeRejected, load_dataset, summarize, validate_episode
    from taskgraph.errors import printable

    graph = tg.load(args.task) if args.task else None
    if args.plot and not args.plot.lower().endswith((".png", ".svg", ".pdf")):
        raise DatasetError(f"{args.plot}: error: the plot must end in .png, .svg or .pdf")
    dataset = load_dataset(args.dataset, graph)
    info = summarize(dataset)
    if graph is not None:
        invalid = []
        for number, episode in enumerate(dataset.episodes):
            try:
                validate_episode(graph, episode, allow_partial=True)
            except EpisodeRejected as exc:
                invalid.append({"episode": number, "source": episode.source, "reason": exc.reason})
        info["invalid"] = invalid
    if args.plot:
        plot_dataset(dataset, Path(args.plot))
        info["plot"] = args.plot
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(printable(render_summary(info)))  # subjects and sessions are the dataset's text
        if args.plot:
            print(f"wrote {args.plot}")
    return 1 if info.get("invalid") else 0  # as aog record does when it refuses an episode
