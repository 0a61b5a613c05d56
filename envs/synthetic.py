"""Synthetic subjects: whole-task demonstrations from a workspace layout and a person's style.

A *layout* (``tasks/<task>.layout.yaml``, next to the task file) says where the hand rests and,
for every action of the task, where the hand goes and what kind of motion it makes
(:data:`MOTIONS`: ``reach_and_take``, ``bring_back``, ``drawing``, ``cutting``, ``gluing``,
``writing``, ``sticking``). A *subject* (:class:`Subject`) is a named set of style parameters
(speed, path curvature and the side it bends to, lift, overshoot, tremor, a body offset, sensor
jitter and smoothing) with its own seed. :func:`synthesize_episodes` chains one action's motion
after another along executions drawn uniformly from the task graph, each starting where the
previous one ended, and passes the result through a Kinect-like sensor model
(:func:`envs.motion.kinect_sensor`).

Positions are metres in the layout's coordinate frame (``kinect_camera`` for the bundled card
task: x lateral, y up, z away from the camera), sampled at :data:`FPS` = 20 Hz.
:data:`DEFAULT_SUBJECT` is fitted to actor A of the public Kinect dataset
(``bench/synthetic_fit.py`` prints the comparison).
"""

from __future__ import annotations

import math
import os
import random
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from . import motion
from .episode import Episode
from .motion import MOTIONS, MotionKind

__all__ = [
    "DEFAULT_SUBJECT",
    "FPS",
    "MAX_ACTION_SECONDS",
    "MOTIONS",
    "SUBJECTS",
    "ActionSpec",
    "Layout",
    "LayoutError",
    "MotionKind",
    "Subject",
    "SyntheticError",
    "UnknownSubjectError",
    "action_statistics",
    "default_layout_path",
    "get_subject",
    "load_layout",
    "resolve_layout",
    "rest_position",
    "subject_places",
    "synthesize_action",
    "synthesize_episode",
    "synthesize_episodes",
]

FPS = 20.0
MAX_ACTION_SECONDS = 600.0  # a synthesised action lasting longer comes from a mistyped layout, not a person
_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}


class SyntheticError(ValueError):
    """Bad input to the synthetic human model. The CLI maps it to exit 2."""

    exit_code = 2


class LayoutError(SyntheticError):
    """A layout file is missing, malformed, or does not match its task's actions."""


class UnknownSubjectError(SyntheticError):
    """A subject name that is not in :data:`SUBJECTS`."""


# --------------------------------------------------------------------------------------------
# Layouts


@dataclass(frozen=True)
class ActionSpec:
    """Where one action takes the hand and how (all lengths in metres).

    ``target`` is where the action ends; ``place`` names it when it is one of the layout's
    places (an item); ``duration`` is seconds for a subject of speed 1 and, for a reach, holds
    for a reach of ``distance`` (None: the distance from the rest pose to ``target``);
    ``curve`` and ``overshoot`` scale the subject's curvature and overshoot; ``lift`` is the via point's height;
    ``amplitude`` (3,) and ``frequency`` (Hz) shape the strokes.

    ``origin`` (the layout's ``from``: where the action usually starts) makes the action move the
    hand *relative* to where it is: it ends at ``target + (1 - pull) * (start - origin)``, i.e. at
    ``target`` when it starts at ``origin``, and otherwise by the usual displacement
    ``target - origin`` corrected by the fraction ``pull`` of the way back to its site. Without an
    origin the action always ends at ``target`` (``pull`` = 1).
    """

    name: str
    motion: str
    target: np.ndarray
    duration: float
    place: str | None = None
    distance: float | None = None
    curve: float = 1.0
    lift: float = 0.0
    overshoot: float = 1.0
    amplitude: np.ndarray = field(default_factory=lambda: np.zeros(3))
    frequency: float = 0.0
    origin: np.ndarray | None = None
    pull: float = 1.0

    def end_point(self, start: np.ndarray, target: np.ndarray, origin: np.ndarray | None) -> np.ndarray:
        """Where the action ends when it starts at ``start`` (``target``, ``origin``: placed for a subject)."""
        if origin is None:
            return target
        return target + (1.0 - self.pull) * (start - origin)


@dataclass(frozen=True)
class Layout:
    """A task's workspace: rest pose, named places (items) and one :class:`ActionSpec` per action."""

    path: Path | None
    task: str
    frame: str
    up: np.ndarray
    rest: np.ndarray
    places: dict[str, np.ndarray]
    actions: dict[str, ActionSpec]


def default_layout_path(graph) -> Path:
    """``<task file without .aog>.layout.yaml`` next to the task file.

    A graph parsed from text (no source file) falls back to the bundled tasks' folder
    (:data:`envs.TASKS_DIR`): ``<graph.name>.layout.yaml`` there.
    """
    from . import TASKS_DIR

    source = graph.source
    if source and source not in ("<string>", "<text>") and Path(source).suffix == ".aog":
        return Path(source).with_suffix("").with_suffix(".layout.yaml")
    return TASKS_DIR / f"{graph.name}.layout.yaml"


def _vector(where: str, what: str, value, scale: float) -> np.ndarray:
    if (
        not isinstance(value, (list, tuple))
        or len(value) != 3
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    ):
        raise LayoutError(f"{where}: {what} must be a list of 3 finite numbers [x, y, z]; got {value!r}")
    return np.asarray(value, dtype=np.float64) * scale


def _finite(value) -> bool:
    """math.isfinite of a number, False (not OverflowError) for an int past the float range."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _number(where: str, what: str, value, *, positive: bool = False, minimum: float | None = None) -> float:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not _finite(value):
        raise LayoutError(f"{where}: {what} must be a number; got {value!r}{_exponent_hint(value)}")
    if positive and value <= 0:
        raise LayoutError(f"{where}: {what} must be > 0; got {value!r}")
    if minimum is not None and value < minimum:
        raise LayoutError(f"{where}: {what} must be >= {minimum}; got {value!r}")
    return float(value)


def _exponent_hint(value) -> str:
    """For a number YAML 1.1 read as a string ('1e300'): how to write it so that YAML reads a number."""
    if not isinstance(value, str):
        return ""
    match = re.fullmatch(r"([-+]?[0-9]+)(?:\.([0-9]*))?[eE]([-+]?)([0-9]+)", value.strip())
    if match is None:
        return ""
    whole, fraction, sign, exponent = match.groups()
    return (f" (YAML reads a number with an exponent only with a decimal point and a signed exponent: "
            f"write {whole}.{fraction or 0}e{sign or '+'}{exponent})")


_TOP_KEYS = {"task", "units", "frame", "up", "rest", "places", "actions", "description"}
_ACTION_KEYS = {"motion", "to", "from", "pull", "duration", "distance", "curve", "lift", "overshoot", "amplitude", "frequency"}


def load_layout(path: str | os.PathLike | None, graph) -> Layout:
    """Read and check a layout YAML file against a task graph.

    Parameters
    ----------
    path : path or None
        The YAML file; None means :func:`default_layout_path` of ``graph``.
    graph : taskgraph.AndOrGraph
        The task; the layout must have exactly its actions.

    Raises
    ------
    LayoutError
        The file is missing or not YAML, a key is unknown or mistyped, a motion kind or place is
        unknown, or the layout lacks an action of the task or names one the task lacks. The
        message starts with the file's path.
    """
    path = Path(path) if path is not None else default_layout_path(graph)
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise LayoutError(
            f"{where}: layout file not found: synthetic subjects need one beside the task file, saying where "
            "each action's objects are (see docs/environments.md)"
        ) from None
    except OSError as exc:
        raise LayoutError(f"{where}: cannot read the layout: {exc.strerror or exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f":{mark.line + 1}:{mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise LayoutError(f"{where}{at}: not valid YAML: {problem}") from exc
    if not isinstance(data, dict):
        raise LayoutError(f"{where}: a layout must be a YAML mapping with keys 'rest', 'places' and 'actions'")
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise LayoutError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; allowed: {', '.join(sorted(_TOP_KEYS))}")
    if "task" in data and data["task"] != graph.name:
        raise LayoutError(f"{where}: the layout is for task {data['task']!r}, not {graph.name!r}")
    units = data.get("units", "m")
    if not isinstance(units, str) or units not in _UNITS:
        raise LayoutError(f"{where}: units must be one of {', '.join(_UNITS)}; got {units!r}")
    scale = _UNITS[units]
    frame = str(data.get("frame", "unknown"))
    up = _vector(where, "'up'", data.get("up", [0, 1, 0]), 1.0)
    if np.linalg.norm(up) == 0:
        raise LayoutError(f"{where}: 'up' must not be the zero vector")
    if "rest" not in data:
        raise LayoutError(f"{where}: missing 'rest' (where the hand waits, [x, y, z] in {units})")
    rest = _vector(where, "'rest'", data["rest"], scale)
    places_raw = data.get("places") or {}
    if not isinstance(places_raw, dict):
        raise LayoutError(f"{where}: 'places' must be a mapping of name -> [x, y, z]")
    places = {str(k): _vector(where, f"place {k!r}", v, scale) for k, v in places_raw.items()}

    actions_raw = data.get("actions")
    if not isinstance(actions_raw, dict):
        raise LayoutError(f"{where}: missing 'actions' (a mapping with one entry per action of task {graph.name!r})")
    extra = [a for a in actions_raw if a not in graph.labels]
    if extra:
        raise LayoutError(
            f"{where}: {', '.join(map(repr, extra))} is not an action of task {graph.name!r} "
            f"(its actions: {', '.join(graph.actions)}); remove or rename it"
        )
    missing = [a for a in graph.actions if a not in actions_raw]
    if missing:
        raise LayoutError(
            f"{where}: the layout has no entry for action(s) {', '.join(map(repr, missing))} of task "
            f"{graph.name!r}; add them under 'actions:'"
        )
    actions = {name: _action_spec(where, name, actions_raw[name], places, scale) for name in graph.actions}
    return Layout(path=path, task=graph.name, frame=frame, up=up / np.linalg.norm(up), rest=rest, places=places, actions=actions)


def _action_spec(where: str, name: str, raw, places: dict[str, np.ndarray], scale: float) -> ActionSpec:
    here = f"{where}: action {name!r}"
    if not isinstance(raw, dict):
        raise LayoutError(f"{here} must be a mapping with 'motion', 'to' and 'duration'")
    unknown = sorted(set(raw) - _ACTION_KEYS)
    if unknown:
        raise LayoutError(f"{here}: unknown key(s) {', '.join(map(repr, unknown))}; allowed: {', '.join(sorted(_ACTION_KEYS))}")
    for key in ("motion", "to", "duration"):
        if key not in raw:
            raise LayoutError(f"{here}: missing {key!r}")
    kind_name = raw["motion"]
    if not isinstance(kind_name, str) or kind_name not in MOTIONS:
        raise LayoutError(f"{here}: unknown motion {kind_name!r}; choose one of {', '.join(MOTIONS)}")
    kind = MOTIONS[kind_name]
    to, place = raw["to"], None
    if isinstance(to, str):
        if to not in places:
            known = ", ".join(places) or "none defined"
            raise LayoutError(f"{here}: 'to' names place {to!r}, which is not under 'places' ({known})")
        target, place = places[to], to
    else:
        target = _vector(where, f"action {name!r} 'to'", to, scale)
    origin = None
    if "from" in raw:
        origin = _vector(where, f"action {name!r} 'from'", raw["from"], scale)
    elif "pull" in raw:
        raise LayoutError(f"{here}: 'pull' needs 'from' (where the action usually starts)")
    pull = _number(here, "'pull'", raw.get("pull", 0.3 if origin is not None else 1.0), minimum=0.0)
    if pull > 1.0:
        raise LayoutError(f"{here}: 'pull' must be in [0, 1]; got {pull!r}")
    distance = raw.get("distance")
    if distance is not None:
        distance = _number(here, "'distance'", distance, positive=True) * scale
    amplitude = raw.get("amplitude", list(kind.amplitude_cm))
    amplitude = _vector(where, f"action {name!r} 'amplitude'", amplitude, scale if "amplitude" in raw else 0.01)
    return ActionSpec(
        name=name,
        motion=kind_name,
        target=target,
        place=place,
        duration=_number(here, "'duration'", raw["duration"], positive=True),
        distance=distance,
        curve=_number(here, "'curve'", raw.get("curve", 1.0), minimum=0.0),
        overshoot=_number(here, "'overshoot'", raw.get("overshoot", 1.0), minimum=0.0),
        lift=_number(here, "'lift'", raw["lift"]) * scale if "lift" in raw else kind.lift_cm * 0.01,
        amplitude=np.abs(amplitude),
        frequency=_number(here, "'frequency'", raw.get("frequency", kind.frequency), minimum=0.0),
        origin=origin,
        pull=pull,
    )


# --------------------------------------------------------------------------------------------
# Subjects


@dataclass(frozen=True)
class Subject:
    """A synthetic person: style parameters and a seed.

    Attributes
    ----------
    name, description : str
    speed : float
        Multiplies the pace of every motion (durations are divided by it).
    curvature : float
        Sideways bend of a reach's via point, as a fraction of the reach's length.
    side : float
        +1 or -1: which way reaches bend (mirrored for a left-handed-like style).
    lift : float
        Multiplies the layout's via-point heights.
    overshoot : float
        Fraction of a reach's length by which the hand passes the target before settling.
    tremor_cm : float
        Standard deviation of a 6 Hz hand tremor (cm per axis).
    body_offset_cm : (3,) floats
        Where this person sits relative to the layout (shifts every position, cm).
    jitter_cm : float
        Sensor noise standard deviation (cm per axis).
    smoothing : float in [0, 1)
        Strength of the sensor's alpha-beta smoothing (0: raw measurements).
    stroke_scale : float
        Multiplies the amplitude of the manipulation strokes.
    variability : float
        Trial-to-trial spread: log-normal standard deviation of durations and stroke amplitudes,
        and ``8 * variability`` cm of target scatter.
    placement_cm : float
        How far (standard deviation, cm, in the table plane) this person's items sit from the
        layout's; fixed per subject by ``seed``.
    seed : int
        Fixes the placement and decorrelates this subject's episodes from another's.
    """

    name: str
    description: str = ""
    speed: float = 1.0
    curvature: float = 0.12
    side: float = 1.0
    lift: float = 1.0
    overshoot: float = 0.04
    tremor_cm: float = 0.02
    body_offset_cm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    jitter_cm: float = 0.08
    smoothing: float = 0.3
    stroke_scale: float = 1.0
    variability: float = 0.1
    placement_cm: float = 0.0
    seed: int = 0

    def __post_init__(self):
        def number(value) -> bool:  # a finite real number (numpy's included), not a bool
            return (isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
                    and _finite(value))

        try:
            offset = np.asarray(self.body_offset_cm, dtype=np.float64)
        except (TypeError, ValueError):
            offset = None
        checks = {
            "speed": number(self.speed) and self.speed > 0,
            "smoothing": number(self.smoothing) and 0.0 <= self.smoothing < 1.0,
            "side": number(self.side),
            "seed": isinstance(self.seed, (int, np.integer)) and not isinstance(self.seed, bool) and self.seed >= 0,
            "body_offset_cm": offset is not None and offset.shape == (3,) and bool(np.isfinite(offset).all()),
        }
        for name in ("curvature", "lift", "overshoot", "tremor_cm", "jitter_cm", "stroke_scale", "variability", "placement_cm"):
            checks[name] = number(getattr(self, name)) and getattr(self, name) >= 0
        wanted = {"speed": "a finite number > 0", "smoothing": "a number in [0, 1)", "side": "a finite number",
                  "seed": "an integer >= 0", "body_offset_cm": "3 finite numbers (cm)"}
        for name, ok in checks.items():
            if not ok:
                raise SyntheticError(f"subject {self.name!r}: {name} must be {wanted.get(name, 'a finite number >= 0')}; "
                                     f"got {getattr(self, name)!r}")
        object.__setattr__(self, "seed", int(self.seed))  # numpy's integers, as synthesize_episodes takes them


SUBJECTS: dict[str, Subject] = {
    s.name: s
    for s in (
        Subject(
            "steady",
            "fitted to actor A of the public Kinect dataset: moderate pace, gentle arcs",
            speed=1.0, curvature=0.12, side=1.0, lift=1.0, overshoot=0.04, tremor_cm=0.02,
            body_offset_cm=(0.0, 0.0, 0.0), jitter_cm=0.08, smoothing=0.3, stroke_scale=1.0,
            variability=0.1, placement_cm=0.0, seed=1,
        ),
        Subject(
            "brisk",
            "fast and direct, overshoots the target; sits right of and nearer the camera",
            speed=1.45, curvature=0.04, side=1.0, lift=0.6, overshoot=0.12, tremor_cm=0.02,
            body_offset_cm=(6.0, 2.0, -8.0), jitter_cm=0.08, smoothing=0.2, stroke_scale=1.3,
            variability=0.12, placement_cm=2.0, seed=2,
        ),
        Subject(
            "careful",
            "slow, wide lifted arcs, no overshoot; sits left of and further from the camera",
            speed=0.65, curvature=0.28, side=1.0, lift=1.8, overshoot=0.0, tremor_cm=0.01,
            body_offset_cm=(-7.0, -2.0, 8.0), jitter_cm=0.06, smoothing=0.35, stroke_scale=0.7,
            variability=0.08, placement_cm=2.0, seed=3,
        ),
        Subject(
            "lefty",
            "arcs bend the other way (a left-handed-like path), low lift; sits well to the left",
            speed=1.1, curvature=0.22, side=-1.0, lift=0.5, overshoot=0.06, tremor_cm=0.02,
            body_offset_cm=(-12.0, 1.0, 2.0), jitter_cm=0.08, smoothing=0.3, stroke_scale=1.1,
            variability=0.1, placement_cm=3.0, seed=4,
        ),
        Subject(
            "shaky",
            "visible tremor and a noisy, heavily smoothed sensor; sits higher and further back",
            speed=0.85, curvature=0.15, side=1.0, lift=1.2, overshoot=0.08, tremor_cm=0.1,
            body_offset_cm=(4.0, 6.0, 6.0), jitter_cm=0.2, smoothing=0.5, stroke_scale=1.0,
            variability=0.15, placement_cm=2.0, seed=5,
        ),
    )
}

DEFAULT_SUBJECT = "steady"


def get_subject(subject: str | Subject) -> Subject:
    """A :class:`Subject` given itself or its name in :data:`SUBJECTS`."""
    if isinstance(subject, Subject):
        return subject
    if isinstance(subject, str) and subject in SUBJECTS:
        return SUBJECTS[subject]
    raise UnknownSubjectError(f"unknown synthetic subject {subject!r}; choose one of {', '.join(SUBJECTS)}")


def _offset(subject: Subject, name: str) -> np.ndarray:
    """The subject's fixed scatter of one place (metres, in the table plane: no vertical part)."""
    if subject.placement_cm <= 0:
        return np.zeros(3)
    rng = np.random.default_rng([subject.seed, zlib.crc32(name.encode())])
    shift = rng.normal(0.0, subject.placement_cm * 0.01, size=3)
    return shift  # the vertical part is removed by the caller, which knows the up vector


def _placed(layout: Layout, subject: Subject, point: np.ndarray, name: str) -> np.ndarray:
    shift = _offset(subject, name)
    shift = shift - np.dot(shift, layout.up) * layout.up
    return point + np.asarray(subject.body_offset_cm) * 0.01 + shift


def rest_position(layout: Layout, subject: str | Subject) -> np.ndarray:
    """Where ``subject``'s hand rests at the start of an episode (metres, (3,))."""
    return _placed(layout, get_subject(subject), layout.rest, "<rest>")


def subject_places(layout: Layout, subject: str | Subject) -> dict[str, np.ndarray]:
    """The layout's places as ``subject`` has them (body offset and placement scatter applied).

    An item's scatter is that of the actions that go to it, so a take ends on its item.
    """
    subject = get_subject(subject)
    owner = {spec.place: name for name, spec in layout.actions.items() if spec.place is not None}
    return {place: _placed(layout, subject, point, owner.get(place, place)) for place, point in layout.places.items()}


# --------------------------------------------------------------------------------------------
# Synthesis


def synthesize_action(graph, layout: Layout, subject: str | Subject, action: str | int, start_position, rng) -> np.ndarray:
    """One action's motion from ``start_position``: the frames after it, hand tremor included.

    Parameters
    ----------
    graph : taskgraph.AndOrGraph
    layout : Layout
        From :func:`load_layout` for ``graph``.
    subject : str or Subject
    action : str or int
        The action's name or label.
    start_position : array (3,)
        Where the hand is (metres).
    rng : numpy Generator

    Returns
    -------
    positions : array (T, 3), float64
        True wrist positions in metres at 20 Hz; frame k is (k + 1) / 20 s after the start, so
        consecutive actions chain without a repeated frame. Sensor jitter is not included (it
        belongs to the episode: :func:`envs.motion.kinect_sensor`).
    """
    subject = get_subject(subject)
    name = graph.resolve(action)
    if name not in layout.actions:
        raise LayoutError(f"{layout.path}: the layout has no entry for action {name!r}; add it under 'actions:'")
    spec = layout.actions[name]
    kind = MOTIONS[spec.motion]
    start = np.asarray(start_position, dtype=np.float64)
    target = _placed(layout, subject, spec.target, name)
    origin = None if spec.origin is None else _placed(layout, subject, spec.origin, name)
    target = spec.end_point(start, target, origin)
    target = target + rng.normal(0.0, 0.08 * subject.variability, size=3)  # 8 * variability cm of scatter
    distance = float(np.linalg.norm(target - start))
    duration = spec.duration / subject.speed * math.exp(rng.normal(0.0, subject.variability))
    if kind.reach:
        reference = spec.distance or float(np.linalg.norm(spec.target - layout.rest)) or distance
        duration *= math.sqrt(max(distance, 1e-3) / max(reference, 1e-3))  # 0 when 'to' is 'rest' and the hand is there
    if not duration <= MAX_ACTION_SECONDS:  # NaN too
        raise LayoutError(
            f"{layout.path}: action {name!r} would last {duration:.4g} s, more than {MAX_ACTION_SECONDS:g} s; "
            "check its 'duration', 'distance' and 'to' (and the layout's units)"
        )
    frames = max(2, round(duration * FPS))
    via = motion.via_point(start, target, layout.up, subject.curvature * spec.curve, subject.side, spec.lift * subject.lift)
    path = motion.curved_reach(start, target, via, frames, overshoot=subject.overshoot * spec.overshoot if kind.reach else 0.0)
    if not kind.reach and spec.frequency > 0 and np.any(spec.amplitude > 0):
        amplitude = spec.amplitude * subject.stroke_scale * math.exp(rng.normal(0.0, subject.variability))
        path = path + motion.strokes(
            frames, FPS, spec.frequency * subject.speed, amplitude, np.asarray(kind.harmonics), np.asarray(kind.phases), rng
        )
    return path + motion.tremor(frames, subject.tremor_cm * 0.01, FPS, rng)


def synthesize_episode(
    graph,
    layout: Layout,
    subject: str | Subject,
    rng: np.random.Generator,
    *,
    execution: list[str] | None = None,
    session: str = "0",
) -> Episode:
    """One whole-task episode: an execution (drawn uniformly from ``graph`` with ``rng`` unless
    given), one motion per action chained from the rest pose, seen through the sensor model.

    Returns an :class:`Episode` (kind ``"task"``; ``meta["execution"]`` the action names and
    ``meta["action_frames"]`` their frame counts).
    """
    import taskgraph as tg

    subject = get_subject(subject)
    if execution is None:
        execution = tg.sample_execution(graph, random.Random(int(rng.integers(2**63))))
    position = rest_position(layout, subject)
    chunks, labels = [], []
    for name in execution:
        name = graph.resolve(name)
        chunk = synthesize_action(graph, layout, subject, name, position, rng)  # (T_a, 3)
        chunks.append(chunk)
        labels.append(np.full(len(chunk), graph.labels[name], dtype=np.int64))
        position = chunk[-1]
    clean = np.concatenate(chunks) if chunks else np.zeros((0, 3))  # (T, 3)
    reported = motion.kinect_sensor(clean, subject.jitter_cm * 0.01, subject.smoothing, rng, FPS)
    frames = len(reported)
    return Episode(
        positions=reported.astype(np.float32),
        labels=np.concatenate(labels) if labels else np.zeros(0, dtype=np.int64),
        valid=np.ones(frames, dtype=bool),
        timestamps=np.arange(frames, dtype=np.float64) / FPS,
        subject=subject.name,
        session=session,
        kind="task",
        source=f"synthetic:{subject.name}",
        meta={
            "execution": list(execution),
            "action_frames": [len(c) for c in chunks],
            "layout": str(layout.path) if layout.path else None,
        },
    )


def synthesize_episodes(
    graph, *, subject: str | Subject, episodes: int, seed: int, layout: Layout | str | os.PathLike | None = None
) -> list[Episode]:
    """``episodes`` whole-task episodes of ``subject``; the same seed gives identical arrays.

    Episode ``i`` draws everything (its execution, via
    :func:`taskgraph.sample_execution`, and its motion) from
    ``numpy.random.default_rng([seed, i, subject.seed])``, so it does not depend on how many
    episodes are asked for, and two subjects do not share noise.

    Parameters
    ----------
    graph : taskgraph.AndOrGraph
    subject : str or Subject
    episodes : int >= 0
    seed : int >= 0
    layout : Layout, path or None
        None reads :func:`default_layout_path` of ``graph``.

    Raises
    ------
    SyntheticError
        A negative or non-integer count or seed; LayoutError, UnknownSubjectError likewise.
    """
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 0:
        raise SyntheticError(f"episodes must be an integer >= 0; got {episodes!r}")
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise SyntheticError(f"seed must be an integer >= 0; got {seed!r}")
    subject = get_subject(subject)
    layout = resolve_layout(layout, graph)
    return [
        synthesize_episode(graph, layout, subject, np.random.default_rng([int(seed), i, subject.seed]), session=str(i))
        for i in range(episodes)
    ]


def resolve_layout(layout, graph) -> Layout:
    """``layout`` itself if it is a :class:`Layout` of ``graph``'s task, else :func:`load_layout` of it (a path or None)."""
    if isinstance(layout, Layout):
        missing = [a for a in graph.actions if a not in layout.actions]
        if missing or layout.task != graph.name:
            raise LayoutError(
                f"{layout.path}: this layout is for task {layout.task!r} and lacks {', '.join(missing) or 'nothing'}; "
                f"load the layout of task {graph.name!r}"
            )
        return layout
    return load_layout(layout, graph)


def action_statistics(episodes, graph) -> dict[str, dict[str, float]]:
    """Per action: number of segments, mean duration (s) and mean wrist speed (cm/s).

    A segment is a run of one label. Its duration is its frame count over the frame rate (from
    the timestamps); its speed is the mean frame-to-frame displacement over its frames (the step
    into its first frame included when the segment is not the episode's first) times the rate.
    Frames marked invalid are skipped. Episodes are in metres; speeds are reported in cm/s.

    Returns
    -------
    dict
        action name -> ``{"count", "duration_s", "speed_cm_s"}`` for every action with a segment.
    """
    durations: dict[str, list[float]] = {}
    speeds: dict[str, list[float]] = {}
    names = {v: k for k, v in graph.labels.items()}
    for ep in episodes:
        if ep.frames < 2:
            continue
        fps = 1.0 / float(np.median(np.diff(ep.timestamps)))
        wrist = ep.positions[:, 0, :].astype(np.float64)  # (T, 3)
        step = np.linalg.norm(np.diff(wrist, axis=0), axis=1)  # (T-1,), step[k] is frame k -> k+1
        ok = ep.valid[1:] & ep.valid[:-1]
        for label, a, b in ep.segments():
            name = names.get(label)
            if name is None:
                continue
            moves = step[max(a - 1, 0) : b - 1][ok[max(a - 1, 0) : b - 1]]
            durations.setdefault(name, []).append((b - a) / fps)
            if len(moves):
                speeds.setdefault(name, []).append(float(moves.mean()) * fps * 100.0)
    return {
        name: {
            "count": len(durations[name]),
            "duration_s": float(np.mean(durations[name])),
            "speed_cm_s": float(np.mean(speeds.get(name, [math.nan]))),
        }
        for name in graph.actions
        if name in durations
    }
