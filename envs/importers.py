"""Importers that turn outside recordings into :class:`envs.episode.Episode` objects.

- :func:`import_kinect`: the paper's public Kinect dataset (a joblib pickle). This is the only
  place in the project that loads a pickle; loading a pickle can run arbitrary code, so only
  load files you trust.
- :func:`import_csv`: a user's own recording, columns ``t,x,y,z,label`` (plus optional
  ``episode`` and ``valid``).

Both raise :class:`envs.dataset.DatasetError` (exit 2) for input they cannot use. Neither checks
episodes against the task graph's order of actions: :func:`envs.dataset.validate_episode` does.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import re
import warnings
from pathlib import Path

import numpy as np

from .dataset import is_valid_text
from .episode import KINDS, Episode
from .errors import DatasetError, MissingSplitError
from .validate import MAX_POSITION_M, MAX_SECONDS

__all__ = [
    "CSV_COLUMNS",
    "KINECT_FPS",
    "KINECT_FRAME",
    "KINECT_SUBJECTS",
    "MAX_CSV_SECONDS",
    "UNIT_SCALE",
    "csv_frame_rate",
    "fill_gaps",
    "import_csv",
    "import_kinect",
]

KINECT_FPS = 20.0  # the paper: "an approximate frequency of 20Hz"
KINECT_FRAME = "kinect_camera"
MAX_KINECT_CM = 1e5  # 1 km: past this a "position" is garbage, and past float32's range it would become inf
MIN_MEDIAN_KINECT_CM = 10.0  # actor A's wrist is a median 78 cm from the camera; a file in metres reads 0.78
_INT64 = np.iinfo(np.int64)  # the range of the labels arrays
#: Split -> subject: actor A recorded the training and validation splits, actor B the test split.
KINECT_SUBJECTS = {"train": "actorA", "valid": "actorA", "test": "actorB"}
#: Unit name -> factor to metres.
UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}
CSV_COLUMNS = ("t", "x", "y", "z", "label")
_CSV_OPTIONAL = ("episode", "valid")
MAX_CSV_SECONDS = MAX_SECONDS  # the dataset's bound, checked as the CSV is read
_TRUE = {"1", "1.0", "true", "yes", "y", "t"}  # 1.0: pandas writes a column with a gap as floats
_FALSE = {"0", "0.0", "false", "no", "n", "f"}


def import_kinect(path: str | os.PathLike, split: str) -> list[Episode]:
    """Load one split of the public Kinect dataset as ``"action"`` episodes.

    The file is a joblib pickle of ``{split: {"traj": [(T, 3) cm], "action": [int], "id": [str],
    ...}}``. Each trajectory becomes one episode: positions converted from centimetres to metres
    (float32, one joint), timestamps ``frame / 20`` s, every label the clip's action, ``valid``
    where the position is finite, subject ``actorA`` (train, valid) or ``actorB`` (test), session
    the split name, source ``kinect:FILE#SPLIT/I`` and ``meta["id"]`` the dataset's clip id.

    Warning: loading a pickle can run code. Only load files you trust.
    """
    path = Path(path)
    if split not in KINECT_SUBJECTS:
        raise DatasetError(f"unknown split {split!r}; expected one of: {', '.join(KINECT_SUBJECTS)}")
    if path.is_dir():
        raise DatasetError(f"{path}: error: is a folder; give the public Kinect dataset's file (a joblib .pkl)")
    if not path.is_file():
        raise DatasetError(f"{path}: error: no such file (the public Kinect dataset, a joblib .pkl)")
    _check_file_name(path)
    import joblib  # the project's only pickle load

    try:
        data = joblib.load(path)
    except Exception as exc:  # a pickle can fail in any way: report it as a bad file
        raise DatasetError(f"{path}: error: cannot read it as a joblib pickle ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: error: expected a dict of splits; got {type(data).__name__}")
    if split not in data:
        raise MissingSplitError(
            f"{path}: error: no split {split!r} in this file (it has: {', '.join(map(str, data)) or 'nothing'})",
            splits=[str(key) for key in data],
        )
    part = data[split]
    if not isinstance(part, dict) or not all(k in part for k in ("traj", "action")):
        raise DatasetError(f"{path}: error: split {split!r} must be a dict with lists 'traj' and 'action'")
    trajs, actions = _column(path, split, part, "traj"), _column(path, split, part, "action")
    if not len(trajs):
        raise DatasetError(f"{path}: error: the {split!r} split holds no clips")
    ids = _column(path, split, part, "id") if "id" in part else [None] * len(trajs)
    if not (len(trajs) == len(actions) == len(ids)):
        raise DatasetError(
            f"{path}: error: split {split!r} has {len(trajs)} trajectories, {len(actions)} actions and "
            f"{len(ids)} ids; they must match"
        )
    episodes = []
    for i, (traj, action, clip_id) in enumerate(zip(trajs, actions, ids)):
        where = f"{path}: error: {split}/{i}"
        try:
            cm = np.asarray(traj)
        except (TypeError, ValueError) as exc:  # ragged rows
            raise DatasetError(f"{where}: trajectory is not a (T, 3) array of numbers ({exc})") from exc
        if cm.dtype.kind not in "iuf":
            raise DatasetError(f"{where}: trajectory must hold real numbers; got dtype {cm.dtype}")
        cm = cm.astype(np.float64)
        if cm.ndim != 2 or cm.shape[1] != 3 or cm.shape[0] == 0:
            raise DatasetError(f"{where}: trajectory must be (T, 3) with T >= 1; got {cm.shape}")
        finite = np.isfinite(cm).all(axis=1)  # (T,) frames with a position; the others are marked invalid
        if not finite.any():
            raise DatasetError(f"{where}: no frame of the trajectory holds a finite position")
        if np.abs(cm[finite]).max() > MAX_KINECT_CM:
            raise DatasetError(f"{where}: a position of {np.abs(cm[finite]).max():.4g} cm is out of range "
                               f"(more than {MAX_KINECT_CM:g} cm from the camera); the file's units are cm")
        if isinstance(action, (float, np.floating)) and math.isfinite(action) and float(action).is_integer():
            action = int(action)  # a label saved as a float (3.0): numpy and pandas turn integers into floats
        if isinstance(action, bool) or not isinstance(action, (int, np.integer)):
            shown = str(action) if isinstance(action, (float, np.generic)) else repr(action)  # nan, not np.float64(nan)
            got = (f"an array of shape {np.shape(action)}" if isinstance(action, np.ndarray)
                   else f"{type(action).__name__} {shown:.40}")
            raise DatasetError(f"{where}: action must be one integer label per clip; got {got}")
        if not _INT64.min <= int(action) <= _INT64.max:
            raise DatasetError(f"{where}: action {int(action)} is out of range: labels are 64-bit integers (the "
                               "task's labels are small numbers)")
        frames = cm.shape[0]
        if isinstance(clip_id, bytes):
            clip_id = clip_id.decode("utf-8", "replace")
        meta = {"id": str(clip_id)} if clip_id is not None else {}
        if not is_valid_text(meta.get("id", "")):
            raise DatasetError(f"{where}: clip id {meta['id']!r} is not valid Unicode text")
        episodes.append(Episode(
            positions=(cm * UNIT_SCALE["cm"]).astype(np.float32),  # (T, 3) cm -> m
            labels=np.full(frames, int(action), dtype=np.int64),
            valid=finite,
            timestamps=np.arange(frames, dtype=np.float64) / KINECT_FPS,
            subject=KINECT_SUBJECTS[split],
            session=split,
            kind="action",
            source=f"kinect:{path.name}#{split}/{i}",
            meta=meta,
        ))
    reach = np.concatenate([np.linalg.norm(e.positions[e.valid], axis=-1) for e in episodes]) * 100  # cm
    if np.median(reach) < MIN_MEDIAN_KINECT_CM:  # a wrist a few cm from the camera: the file is in metres
        warnings.warn(f"{path}: split {split!r}: the wrist's median distance from the camera is "
                      f"{np.median(reach):.3g} cm (about 80 cm in the public recordings): the file's units must be "
                      "cm; is this one in metres?", stacklevel=2)
    return episodes


def _check_file_name(path: Path) -> None:
    if not is_valid_text(path.name):
        shown = os.fsencode(path).decode("utf-8", "backslashreplace")  # its bytes, printable
        raise DatasetError(f"{shown}: error: the file name is not valid UTF-8 text; rename the file (its name is "
                           "recorded as the episodes' source)")


def _column(path: Path, split: str, part: dict, key: str) -> list:
    value = part[key]
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__len__"):
        raise DatasetError(f"{path}: error: split {split!r}: {key!r} must be a list; got {type(value).__name__}")
    return list(value)


def _number(where: str, column: str, text: str) -> float:
    if _is_number(text):
        return float(text)
    hint = "; write the decimal mark as '.'" if text.count(",") == 1 and _is_number(text.replace(",", ".")) else ""
    raise DatasetError(f"{where}: column {column!r}: {text!r} is not a number{hint}")


def _is_number(text: str) -> bool:
    """Whether ``text`` is a number as a CSV writes one: what float() reads, but in ASCII and without '_'."""
    if not text.isascii() or "_" in text:  # float() also reads '1_0' and other scripts' digits
        return False
    try:
        float(text)
    except ValueError:
        return False
    return True


def import_csv(
    path: str | os.PathLike,
    graph,
    *,
    units: str = "m",
    kind: str = "task",
    subject: str | None = None,
    session: str = "0",
) -> list[Episode]:
    """Load a CSV recording of one wrist: columns ``t,x,y,z,label`` (any order, a header row).

    ``t`` is in seconds, strictly increasing within an episode; ``x,y,z`` are in ``units``
    (``m``, ``cm`` or ``mm``), converted to metres; ``label`` is an action's name or integer
    label (``3.0`` is label 3: how pandas writes an integer column with a gap). An optional ``episode`` column splits the rows into episodes (in order of first
    appearance); an optional ``valid`` column (1/0, true/false) marks frames where the sensor
    lost the wrist, whose x,y,z may be empty or NaN. Other columns are ignored. Every episode
    gets ``kind``, ``subject`` (default: the file's stem) and ``session``; the source is
    ``csv:FILE`` or ``csv:FILE#EPISODE``.

    Raises :class:`DatasetError` naming ``FILE:LINE`` for a missing column, a value that is
    not a number (numbers are ASCII, without '_'), a NaN, infinite or out-of-range value in a
    valid row (past :data:`envs.validate.MAX_POSITION_M`), an unknown label (integer labels are
    ASCII digits), or a time that is out of range (past :data:`MAX_CSV_SECONDS`) or does not
    increase.
    """
    path = Path(path)
    _check_file_name(path)
    if units not in UNIT_SCALE:
        raise DatasetError(f"unknown units {units!r}; expected one of: {', '.join(UNIT_SCALE)}")
    if kind not in KINDS:
        raise DatasetError(f"kind must be one of {KINDS}; got {kind!r}")
    scale = UNIT_SCALE[units]
    try:
        handle = open(path, newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise DatasetError(f"{path}: error: cannot read it ({exc.strerror or exc})") from exc
    groups: dict[str, dict[str, list]] = {}
    resolved: dict[str, int] = {}
    with handle:
        try:
            first = handle.readline()
            handle.seek(0)
            # the separator is the header's: ',' or, as spreadsheets in some locales save, ';' or a tab
            delimiter = next((d for d in ",;\t" if d in first), ",")
            reader = csv.reader(handle, delimiter=delimiter)
            header = next(reader, None)
        except csv.Error as exc:
            raise DatasetError(f"{path}: error: not a readable CSV file ({exc})") from exc
        except UnicodeDecodeError as exc:
            raise DatasetError(f"{path}: error: not UTF-8 text ({exc})") from exc
        if header is None:
            raise DatasetError(f"{path}: error: the file is empty; expected a header row {','.join(CSV_COLUMNS)}")
        names = [h.strip().lower() for h in header]
        duplicate = sorted({n for n in names if names.count(n) > 1 and n in CSV_COLUMNS + _CSV_OPTIONAL})
        if duplicate:
            raise DatasetError(f"{path}:1: error: duplicate column(s): {', '.join(duplicate)}")
        missing = [c for c in CSV_COLUMNS if c not in names]
        if missing:
            raise DatasetError(
                f"{path}:1: error: missing column(s) {', '.join(missing)}; the header must name "
                f"{','.join(CSV_COLUMNS)} (optionally also episode and valid); found {','.join(names)}"
            )
        col = {c: names.index(c) for c in CSV_COLUMNS + _CSV_OPTIONAL if c in names}
        try:
            for row in reader:
                line = reader.line_num
                where = f"{path}:{line}: error"
                if not row or all(not cell.strip() for cell in row):
                    continue
                if len(row) != len(names):
                    raise DatasetError(f"{where}: expected {len(names)} fields as in the header; found {len(row)}")
                cell = {c: row[i].strip() for c, i in col.items()}
                valid = True
                if "valid" in cell:
                    flag = cell["valid"].lower()
                    if flag not in _TRUE | _FALSE:
                        raise DatasetError(f"{where}: column 'valid': {cell['valid']!r} is not 1/0 or true/false")
                    valid = flag in _TRUE
                t = _number(where, "t", cell["t"])
                if not math.isfinite(t):
                    raise DatasetError(f"{where}: column 't': {cell['t']!r} is not a finite time")
                if abs(t) > MAX_CSV_SECONDS:
                    raise DatasetError(f"{where}: column 't': {cell['t']!r} is out of range: t is in seconds, at "
                                       f"most {MAX_CSV_SECONDS:g} (about 300 years)")
                xyz = []
                for c in ("x", "y", "z"):
                    if not valid and cell[c] == "":
                        xyz.append(math.nan)
                        continue
                    value = _number(where, c, cell[c])
                    if valid and not math.isfinite(value):
                        raise DatasetError(
                            f"{where}: column {c!r}: {cell[c]!r} is not finite; drop the row or add a "
                            "'valid' column with 0 for frames where the sensor lost the wrist"
                        )
                    if valid and abs(value * scale) > MAX_POSITION_M:
                        raise DatasetError(
                            f"{where}: column {c!r}: {cell[c]!r} is out of range: {abs(value * scale):.4g} m is more "
                            f"than {MAX_POSITION_M:g} m from the origin (x,y,z are in {units})"
                        )
                    xyz.append(value)
                text = cell["label"]
                if text not in resolved:
                    try:  # a name, or an integer label in ASCII digits (3.0 too: how pandas writes a label column)
                        integral = re.fullmatch(r"\s*([0-9]+)\.0*\s*", text)
                        resolved[text] = graph.labels[graph.resolve(integral[1] if integral else text)]
                    except KeyError as exc:  # taskgraph.UnknownActionError
                        raise DatasetError(f"{where}: label {text!r}: {exc}") from None
                key = cell.get("episode", "")
                group = groups.setdefault(key, {"t": [], "xyz": [], "label": [], "valid": [], "line": []})
                if group["t"] and t <= group["t"][-1]:
                    which = f" in episode {key!r}" if "episode" in cell else ""
                    raise DatasetError(
                        f"{where}: t={cell['t']} is not after the previous row's t={group['t'][-1]:g} "
                        f"(line {group['line'][-1]}){which}; times must strictly increase"
                    )
                group["t"].append(t)
                group["xyz"].append(xyz)
                group["label"].append(resolved[text])
                group["valid"].append(valid)
                group["line"].append(line)
        except csv.Error as exc:
            raise DatasetError(f"{path}:{reader.line_num}: error: malformed CSV ({exc})") from exc
        except UnicodeDecodeError as exc:
            raise DatasetError(f"{path}: error: not UTF-8 text ({exc})") from exc
    if not groups:
        raise DatasetError(f"{path}: error: no data rows after the header")
    subject = path.stem if subject is None else subject
    episodes = []
    for key, group in groups.items():
        with np.errstate(over="ignore"):  # only a frame marked invalid holds a value past float32's range: inf
            positions = (np.asarray(group["xyz"], dtype=np.float64) * scale).astype(np.float32)  # (T, 3) -> m
        episodes.append(Episode(
            positions=positions,
            labels=np.asarray(group["label"], dtype=np.int64),
            valid=np.asarray(group["valid"], dtype=bool),
            timestamps=np.asarray(group["t"], dtype=np.float64),
            subject=subject,
            session=session,
            kind=kind,
            source=f"csv:{path.name}" + (f"#{key}" if "episode" in col else ""),
        ))
    return episodes


#: fill_gaps fills a gap of at most this many seconds; a longer one (the person left, the recording
#: paused) stays as it is, and the caller says so
MAX_FILL_SECONDS = 60.0


def fill_gaps(episode: Episode, fps: float, longer_than: float = 1.5) -> tuple[Episode, int, int]:
    """``episode`` with a lost frame for each frame missing from its times, as a dataset counts time
    in frames of ``fps``: where two readings lie more than ``longer_than`` periods apart (a CSV that
    leaves out the rows of lost frames), ``round(gap * fps) - 1`` frames go between them, marked
    invalid, with NaN positions, times one period apart and the label of the nearer reading.

    Returns the episode (the same object when nothing is missing), the frames added, and the gaps
    longer than :data:`MAX_FILL_SECONDS` left as they were.
    """
    t = episode.timestamps
    dt = np.diff(t)  # (T-1,) seconds
    gaps = dt * fps  # in periods
    where = np.flatnonzero((gaps > longer_than) & (dt <= MAX_FILL_SECONDS))
    too_long = int(np.count_nonzero(dt > MAX_FILL_SECONDS))
    if not where.size:
        return episode, 0, too_long
    missing = np.maximum(np.rint(gaps[where]).astype(np.int64) - 1, 1)  # (G,) frames each gap lacks
    at = np.repeat(where + 1, missing)  # insert before the reading after the gap
    step = np.concatenate([np.arange(1, k + 1) for k in missing])  # (N,) periods after the reading before
    before = np.repeat(where, missing)
    stamps = t[before] + step / fps
    nearer_after = stamps - t[before] > t[before + 1] - stamps
    labels = np.where(nearer_after, episode.labels[before + 1], episode.labels[before])
    nan = np.full((len(at), *episode.positions.shape[1:]), np.nan, np.float32)
    filled = dataclasses.replace(
        episode,
        positions=np.insert(episode.positions, at, nan, axis=0),
        labels=np.insert(episode.labels, at, labels),
        valid=np.insert(episode.valid, at, False),
        timestamps=np.insert(t, at, stamps),
        meta=dict(episode.meta),
    )
    return filled, len(at), too_long


def csv_frame_rate(episodes) -> float | None:
    """The frame rate the episodes' times give: the inverse of their median interval, as a whole
    number of Hz when within 1 % of one (a 30 Hz sensor's jitter gives 29.94), else to 4 significant
    digits; None when no episode has two frames."""
    intervals = np.concatenate([np.diff(e.timestamps) for e in episodes]) if episodes else np.zeros(0)
    if not intervals.size:
        return None
    rate = 1.0 / float(np.median(intervals))
    whole = float(round(rate))
    return whole if whole and abs(rate / whole - 1.0) <= 0.01 else float(f"{rate:.4g}")
