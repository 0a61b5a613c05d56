"""The demonstration dataset format: a folder with ``dataset.yaml`` and ``episodes/NNNNNN.npz``.

The manifest (``dataset.yaml``) names the task, its graph hash, the label vocabulary, the frame
rate, units, coordinate frame and joints, and lists one entry per episode. Each episode file is
an ``.npz`` archive (read and written with ``allow_pickle=False``) of four arrays: ``positions``
(T, J, 3) float32 metres, ``labels`` (T,) int64, ``valid`` (T,) bool and ``timestamps`` (T,)
float64 seconds. Every file is written atomically (temp file, then rename) and the manifest is
rewritten after each episode file, so a recording killed at any moment leaves a dataset that
loads, holding every episode whose manifest entry was written. ``docs/dataset-format.md`` is the
full specification.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import re
import time
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Self

import numpy as np
import yaml

from taskgraph.atomic import write_bytes, write_text

from .episode import KINDS, Episode, EpisodeError
from .errors import DatasetError, EpisodeRejected, GraphMismatchError
from .validate import check_recording, validate_episode

__all__ = [
    "EPISODES_DIR",
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "Dataset",
    "DatasetError",
    "DatasetWriter",
    "EpisodeRejected",
    "GraphMismatchError",
    "episode_seconds",
    "is_valid_text",
    "load_dataset",
    "open_writer",
    "read_manifest",
    "summarize",
    "validate_episode",
]

FORMAT_VERSION = 1
MANIFEST_NAME = "dataset.yaml"
EPISODES_DIR = "episodes"
UNITS = "m"
ARRAYS = ("positions", "labels", "valid", "timestamps")
ENTRY_KEYS = ("file", "subject", "session", "kind", "frames", "source")
HEADER_KEYS = ("format_version", "task", "graph_hash", "labels", "fps", "units", "frame", "joints")
_EPISODE_FILE = re.compile(r"^(\d{6,})\.npz$")
# What a YAML reader refuses (DEL, C1 controls, U+FFFE, U+FFFF) or reads as a line break (U+0085,
# U+2028, U+2029) and json.dumps(ensure_ascii=False) writes as it is; C0 controls JSON escapes itself.
_YAML_UNSAFE = re.compile("[\x7f-\x9f\u2028\u2029\ufffe\uffff]")


# --- the manifest -------------------------------------------------------------------------------
def _jsonable(value):
    """Convert episode metadata to plain JSON values (numpy scalars and arrays included)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (set, frozenset, tuple)):
        return list(value)
    return str(value)


def is_valid_text(text: str) -> bool:
    """Whether ``text`` is valid Unicode that UTF-8 can encode (no lone surrogate, as Python makes
    of bytes that are not UTF-8 in a command-line argument or a file name)."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _escape(match: re.Match) -> str:
    return f"\\u{ord(match.group()):04x}"


def _entry_line(entry: dict, where: str) -> str:
    """One manifest entry as a YAML flow mapping on one line (JSON syntax, which YAML reads).

    JSON leaves some characters as they are that YAML refuses or reads as a line break; they are
    written as ``\\uXXXX`` escapes, which JSON and YAML both read back exactly. Text that is not
    valid Unicode is refused with a :class:`DatasetError` starting with ``where``.
    """
    text = json.dumps(entry, ensure_ascii=False, default=_jsonable)
    if not is_valid_text(text):
        key = next(k for k, v in entry.items()
                   if not is_valid_text(json.dumps(v, ensure_ascii=False, default=_jsonable)))
        raise DatasetError(f"{where}: {key} {entry[key]!r} is not valid Unicode text (bytes that are not UTF-8?); "
                           "a manifest holds UTF-8 text only")
    return "  - " + _YAML_UNSAFE.sub(_escape, text) + "\n"


def _header_text(header: dict) -> str:
    """The manifest's keys but ``episodes``: ours in their order, then any a user added, kept as they were."""
    ordered = {k: header[k] for k in HEADER_KEYS} | {k: v for k, v in header.items() if k not in HEADER_KEYS}
    return yaml.safe_dump(ordered, sort_keys=False, allow_unicode=True)


def _fail(where: Path, message: str) -> DatasetError:
    return DatasetError(f"{where}: error: {message}")


def read_manifest(path: str | os.PathLike) -> dict:
    """Read and check ``dataset.yaml`` of the dataset folder ``path``; return it as a dict.

    Raises :class:`DatasetError` when the folder or its manifest is missing, unreadable, of
    an unknown format version, or lacks a key.
    """
    root = Path(path)
    if root.is_file():
        raise _fail(root, "is a file, not a dataset folder")
    if not root.exists():
        raise _fail(root, "no such folder (record a dataset there with 'aog record')")
    manifest_path = root / MANIFEST_NAME
    if not manifest_path.is_file():
        raise _fail(root, f"not a dataset: {MANIFEST_NAME} not found (record one with 'aog record')")
    try:
        # libyaml's loader when present: 4000 entries in 0.5 s instead of 4.3 s
        data = yaml.load(manifest_path.read_text(encoding="utf-8"), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise _fail(manifest_path, f"unreadable manifest: {exc}".splitlines()[0]) from exc
    if not isinstance(data, dict):
        raise _fail(manifest_path, "the manifest must be a YAML mapping")
    if "format_version" not in data:
        raise _fail(manifest_path, "missing key format_version: this is not an aog-hrc dataset manifest")
    version = data["format_version"]
    if not isinstance(version, int) or isinstance(version, bool) or version != FORMAT_VERSION:
        raise _fail(
            manifest_path,
            f"format version {version!r} is not supported (this aog-hrc reads version {FORMAT_VERSION}); "
            "use the aog-hrc version that wrote it",
        )
    missing = [k for k in HEADER_KEYS if k not in data]
    if missing:
        raise _fail(manifest_path, f"missing key(s): {', '.join(missing)}")
    if data["units"] != UNITS:
        raise _fail(manifest_path, f"units must be {UNITS!r}; got {data['units']!r}")
    labels = data["labels"]
    if not isinstance(labels, dict) or not all(isinstance(v, int) and not isinstance(v, bool) for v in labels.values()):
        raise _fail(manifest_path, "labels must map action names to integer labels")
    joints = data["joints"]
    if not isinstance(joints, list) or not joints or not all(isinstance(j, str) for j in joints):
        raise _fail(manifest_path, "joints must be a non-empty list of joint names")
    fps = data["fps"]
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (math.isfinite(fps) and fps > 0):
        raise _fail(manifest_path, f"fps must be a positive number; got {data['fps']!r}")
    if "episodes" not in data:
        raise _fail(manifest_path, "missing key(s): episodes (an empty dataset has 'episodes: []')")
    episodes = data["episodes"] or []  # an empty value, as YAML reads 'episodes:', is an empty list
    if not isinstance(episodes, list):
        raise _fail(manifest_path, "episodes must be a list")
    files: dict[tuple, int] = {}
    for number, entry in enumerate(episodes):
        _check_entry(manifest_path, number, entry)
        key = Path(entry["file"]).parts  # episodes/./x.npz and episodes//x.npz are episodes/x.npz
        if key in files:
            raise _fail(manifest_path, f"episode entry {number} lists {entry['file']!r} again (entry "
                        f"{files[key]} lists it first); each episode file is listed once")
        files[key] = number
    data["episodes"] = episodes
    return data


def _check_entry(manifest_path: Path, number: int, entry) -> None:
    where = f"episode entry {number}"
    if not isinstance(entry, dict):
        raise _fail(manifest_path, f"{where} must be a mapping")
    missing = [k for k in ENTRY_KEYS if k not in entry]
    if missing:
        raise _fail(manifest_path, f"{where} lacks key(s): {', '.join(missing)}")
    file = entry["file"]
    parts = Path(str(file)).parts
    if not isinstance(file, str) or Path(file).is_absolute() or ".." in parts or len(parts) < 1:
        raise _fail(manifest_path, f"{where}: file must be a relative path inside the dataset; got {file!r}")
    if entry["kind"] not in KINDS:
        raise _fail(manifest_path, f"{where}: kind must be one of {KINDS}; got {entry['kind']!r}")
    if not isinstance(entry["frames"], int) or entry["frames"] < 0:
        raise _fail(manifest_path, f"{where}: frames must be a non-negative integer; got {entry['frames']!r}")
    if entry.get("meta") is not None and not isinstance(entry["meta"], dict):
        raise _fail(manifest_path, f"{where}: meta must be a mapping (or absent); got {entry['meta']!r}")


def _check_graph(root: Path, manifest: dict, graph) -> None:
    if graph is None:
        return
    if manifest["graph_hash"] in graph.accepted_hashes:
        if manifest["labels"] != dict(graph.labels):  # the hash matches: the manifest was edited by hand
            raise _fail(root / MANIFEST_NAME, f"labels {manifest['labels']} contradict task {graph.name!r}'s "
                        f"{dict(graph.labels)} although the graph hash matches; restore the manifest's labels")
        if manifest["task"] != graph.name:  # the name is part of the hashed text: edited by hand too
            raise _fail(root / MANIFEST_NAME, f"task {manifest['task']!r} contradicts the task file's name "
                        f"{graph.name!r} although the graph hash matches; restore the manifest's task")
        return
    given = f"task {graph.name!r}" + (f" from {graph.source}" if graph.source else "")
    raise GraphMismatchError(
        f"{root}: error: the dataset was recorded for task {manifest['task']!r} with graph hash "
        f"{manifest['graph_hash']}, but {given} has graph hash {graph.canonical_hash}; "
        "use the task file it was recorded with, or record into a new folder"
    )


# --- episode files ------------------------------------------------------------------------------
def _episode_bytes(episode: Episode) -> bytes:
    buffer = io.BytesIO()
    np.savez(
        buffer,
        positions=np.ascontiguousarray(episode.positions, dtype=np.float32),
        labels=np.ascontiguousarray(episode.labels, dtype=np.int64),
        valid=np.ascontiguousarray(episode.valid, dtype=bool),
        timestamps=np.ascontiguousarray(episode.timestamps, dtype=np.float64),
    )
    return buffer.getvalue()


def _read_episode(root: Path, entry: dict, joints: int) -> Episode:
    path = root / entry["file"]
    if not path.exists():
        raise _fail(path, f"episode file listed in {MANIFEST_NAME} is missing; restore it or remove its entry")
    if not path.is_file():  # a folder, or a pipe that reading would wait on for ever
        raise _fail(path, f"episode file listed in {MANIFEST_NAME} is not a regular file; restore it or remove its "
                    "entry")
    try:
        with open(path, "rb") as fh:
            magic = fh.read(4)
        if magic != b"PK\x03\x04":  # else numpy tries it as a pickle and suggests allow_pickle
            raise _fail(path, "corrupt or truncated episode file: it does not start as an npz archive (a zip of "
                        "arrays) does" + (" (it is empty)" if not magic else ""))
        with np.load(path, allow_pickle=False) as archive:
            missing = [k for k in ARRAYS if k not in archive.files]
            if missing:
                raise _fail(path, f"episode file lacks array(s): {', '.join(missing)}")
            arrays = {k: archive[k] for k in ARRAYS}
    except DatasetError:
        raise
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError) as exc:
        raise _fail(path, f"corrupt or truncated episode file ({type(exc).__name__}: {exc})") from exc
    expected = {"positions": "f", "labels": "iu", "valid": "b", "timestamps": "f"}
    for name, kinds in expected.items():
        if arrays[name].dtype.kind not in kinds:
            raise _fail(path, f"array {name!r} has dtype {arrays[name].dtype}, expected {kinds!r} kind")
    try:
        episode = Episode(
            **arrays,
            subject=str(entry["subject"]),
            session=str(entry["session"]),
            kind=entry["kind"],
            source=str(entry["source"]),
            meta=dict(entry.get("meta") or {}),
        )
    except EpisodeError as exc:
        raise _fail(path, str(exc)) from exc
    if episode.frames != entry["frames"]:
        raise _fail(path, f"holds {episode.frames} frames but {MANIFEST_NAME} says {entry['frames']}")
    if episode.positions.shape[1] != joints:
        raise _fail(path, f"holds {episode.positions.shape[1]} joints but the dataset records {joints}")
    try:
        check_recording(episode)  # what any reader relies on, task or not
    except EpisodeRejected as exc:
        raise _fail(path, str(exc)) from exc
    return episode


# --- reading ------------------------------------------------------------------------------------
class Dataset:
    """A loaded dataset: its manifest, its entries and its episodes (all in memory).

    Attributes
    ----------
    path : Path
        The dataset folder.
    manifest : dict
        ``dataset.yaml`` as read (``episodes`` included).
    entries : list of dict
        One manifest entry per episode, in recording order.
    episodes : list of Episode
        The episodes, in the same order.
    """

    def __init__(self, path: Path, manifest: dict, episodes: list[Episode]):
        self.path = path
        self.manifest = manifest
        self.entries: list[dict] = manifest["episodes"]
        self.episodes = episodes

    task = property(lambda self: self.manifest["task"])
    graph_hash = property(lambda self: self.manifest["graph_hash"])
    labels = property(lambda self: dict(self.manifest["labels"]))
    fps = property(lambda self: float(self.manifest["fps"]))
    joints = property(lambda self: list(self.manifest["joints"]))

    def __len__(self) -> int:
        return len(self.episodes)

    def __iter__(self) -> Iterator[Episode]:
        return iter(self.episodes)

    def __getitem__(self, i: int) -> Episode:
        return self.episodes[i]

    def __repr__(self) -> str:
        return f"Dataset({str(self.path)!r}, task={self.task!r}, episodes={len(self)})"


def load_dataset(path: str | os.PathLike, graph=None) -> Dataset:
    """Load the dataset folder ``path``; with ``graph``, refuse one recorded for another graph.

    Raises :class:`DatasetError` for a missing or malformed manifest, an unknown format
    version, a missing or corrupt episode file (named), an episode breaking a recording rule
    (non-finite valid positions, unordered timestamps), and, with ``graph``, labels the graph
    lacks or a manifest whose labels contradict it; :class:`GraphMismatchError` for a graph
    hash not in ``graph.accepted_hashes`` (its canonical hash, or the one before recur triggers
    were sorted).
    """
    root = Path(path)
    manifest = read_manifest(root)
    _check_graph(root, manifest, graph)
    joints = len(manifest["joints"])
    episodes = [_read_episode(root, entry, joints) for entry in manifest["episodes"]]
    if graph is not None:
        known = set(graph.labels.values())
        for entry, episode in zip(manifest["episodes"], episodes):
            unknown = sorted(set(np.unique(episode.labels).tolist()) - known)
            if unknown:
                raise _fail(root / entry["file"], f"label(s) {unknown} are not actions of task {graph.name!r} "
                            f"(its labels are {sorted(known)})")
    return Dataset(root, manifest, episodes)


# --- writing ------------------------------------------------------------------------------------
class DatasetWriter:
    """Appends episodes to a dataset folder; use :func:`open_writer` to make one.

    Each :meth:`append` writes the episode file atomically, then rewrites ``dataset.yaml``
    atomically to list it, so the dataset loads after every append and after an interruption
    at any point. Past :attr:`LIST_AT_ONCE` entries the manifest is rewritten by an append at
    most every :attr:`LIST_EVERY_S` seconds (a rewrite per episode made recording quadratic:
    1.7 GB written for 4000 small episodes), and always on leaving the ``with`` block (an
    exception included), on :meth:`close` and when the writer is dropped; a kill loses the
    episodes appended since the last rewrite (at most half a second of steady appends). Nothing is
    written before the first append; :meth:`close` of a new dataset that received no episode
    writes an empty one. One writer per dataset at a time.
    """

    LIST_AT_ONCE = 200  # entries up to which every append is listed at once (a rewrite costs little)
    LIST_EVERY_S = 0.5

    def __init__(self, path: Path, header: dict, entries: list[dict], exists: bool):
        self.path = path
        self.header = header
        self.entries = list(entries)
        self.appended = 0
        self._exists = exists
        self._header_text = _header_text(header)
        where = f"{path / MANIFEST_NAME}: error: episode entry"
        self._lines = [_entry_line(e, f"{where} {number}") for number, e in enumerate(self.entries)]
        numbers = [int(m.group(1)) for e in self.entries if (m := _EPISODE_FILE.match(Path(e["file"]).name))]
        self._next = max(numbers, default=-1) + 1
        self._listed = len(self._lines)  # entries the manifest on disk lists
        self._listed_at = -math.inf  # time.monotonic() of the last manifest write
        self._known = {e["sha256"] for e in self.entries if "sha256" in e}

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:  # interrupted: list what was written
            self._list_pending()

    def __del__(self) -> None:  # a writer dropped without close(): list what it wrote
        try:
            self._list_pending()
        except Exception:  # noqa: BLE001, S110 - at interpreter exit the modules it needs may be gone
            pass

    def _list_pending(self) -> None:
        if getattr(self, "_exists", False) and self._listed < len(self._lines):
            self._write_manifest()

    def _write_manifest(self) -> None:
        body = "episodes:\n" + "".join(self._lines) if self._lines else "episodes: []\n"
        write_text(self.path / MANIFEST_NAME, self._header_text + body)
        self._listed, self._listed_at = len(self._lines), time.monotonic()

    def append(self, episode: Episode, *, validate: bool = False, graph=None, allow_partial: bool = False) -> dict:
        """Write one episode; return its manifest entry.

        With ``validate=True`` (which needs ``graph``) the episode is first checked with
        :func:`validate_episode` and nothing is written if it is rejected.
        """
        if not isinstance(episode, Episode):
            raise DatasetError(f"append expects an Episode; got {type(episode).__name__}")
        if validate:
            if graph is None:
                raise DatasetError("append(validate=True) needs the task graph")
            validate_episode(graph, episode, allow_partial=allow_partial)
        joints = len(self.header["joints"])
        if episode.positions.shape[1] != joints:
            raise DatasetError(
                f"{self.path}: error: the episode has {episode.positions.shape[1]} joints but the dataset "
                f"records {joints} ({', '.join(self.header['joints'])})"
            )
        name = f"{EPISODES_DIR}/{self._next:06d}.npz"
        data = _episode_bytes(episode)
        entry = {
            "file": name,
            "subject": str(episode.subject),
            "session": str(episode.session),
            "kind": episode.kind,
            "frames": episode.frames,
            "source": str(episode.source),
            "sha256": hashlib.sha256(data).hexdigest(),
        }
        if episode.meta:
            entry["meta"] = json.loads(json.dumps(episode.meta, default=_jsonable))
        # before any write: an entry the manifest cannot hold leaves no file behind
        line = _entry_line(entry, f"{self.path}: error: the episode ({episode.source or 'no source'})")
        if not self._exists:  # a loadable, empty dataset before the first episode file
            self.path.mkdir(parents=True, exist_ok=True)
            self._write_manifest()
            self._exists = True
        write_bytes(self.path / name, data)
        self.entries.append(entry)
        self._lines.append(line)
        self._next += 1
        self._known.add(entry["sha256"])
        if len(self._lines) <= self.LIST_AT_ONCE or time.monotonic() - self._listed_at >= self.LIST_EVERY_S:
            self._write_manifest()  # the manifest last: the episode exists once it is listed
        self.appended += 1
        return entry

    def holds(self, episode: Episode) -> bool:
        """Whether the dataset already lists an episode file with exactly these bytes (by ``sha256``)."""
        return bool(self._known) and hashlib.sha256(_episode_bytes(episode)).hexdigest() in self._known

    def close(self) -> None:
        """List every episode appended, and make sure the dataset exists (an empty one if nothing was appended)."""
        if not self._exists:
            self.path.mkdir(parents=True, exist_ok=True)
            self._exists = True
            self._write_manifest()
        self._list_pending()


def _is_temp(name: str) -> bool:
    return name.startswith(".") and ".tmp" in name


def _is_leftover(entry: os.DirEntry) -> bool:
    """A temp file of an interrupted atomic write, or an episodes folder holding nothing else."""
    if entry.name == EPISODES_DIR and entry.is_dir():
        return all(_is_temp(e.name) for e in os.scandir(entry.path))
    return _is_temp(entry.name)


def open_writer(
    path: str | os.PathLike,
    graph,
    *,
    fps: float = 20.0,
    frame: str = "kinect_camera",
    joints: tuple[str, ...] | list[str] = ("right_wrist",),
    check_episodes: bool = True,
) -> DatasetWriter:
    """Open the dataset folder ``path`` for appending, or prepare a new one there.

    An existing dataset must have been recorded for the same graph (same hash), frame rate,
    coordinate frame and joints, and (``check_episodes``) every episode file it lists must be
    there: False only checks what the folder is, for a caller that replaces the dataset rather
    than appending to it. Raises :class:`DatasetError` when ``path`` is a file, is a non-empty
    folder that is not a dataset, or holds a dataset that does not match.
    """
    root = Path(path)
    for parent in [root, *root.parents]:
        if parent.exists() and not parent.is_dir():
            what = "is a file" if parent == root else f"cannot be created: {parent} is a file"
            raise _fail(root, f"{what}, not a dataset folder; choose a folder path for the dataset")
    joints = [str(j) for j in joints]
    if not joints:
        raise DatasetError("joints must name at least one joint")
    if not str(frame).isprintable():  # the header is block YAML: no control characters or line breaks
        raise _fail(root, f"the coordinate frame's name must be printable characters; got {frame!r}")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise DatasetError(f"fps must be a positive number; got {fps!r}")
    header = {
        "format_version": FORMAT_VERSION,
        "task": graph.name,
        "graph_hash": graph.canonical_hash,
        "labels": dict(graph.labels),
        "fps": float(fps),
        "units": UNITS,
        "frame": str(frame),
        "joints": joints,
    }
    if (root / MANIFEST_NAME).exists():
        manifest = read_manifest(root)
        _check_graph(root, manifest, graph)
        for key in ("fps", "frame", "joints"):
            if manifest[key] != header[key]:
                raise _fail(
                    root,
                    f"the dataset records {key} {manifest[key]!r}, not {header[key]!r}; "
                    "record into a new folder or match its settings",
                )
        if check_episodes:  # a stat each: appending to a damaged dataset would say all is well
            for entry in manifest["episodes"]:
                if not (root / entry["file"]).is_file():
                    raise _fail(root / entry["file"], f"episode file listed in {MANIFEST_NAME} is missing (or not "
                                "a file): restore it or remove its entry before appending to the dataset")
        kept = {k: v for k, v in manifest.items() if k != "episodes"}  # keys a user added survive an append
        return DatasetWriter(root, kept, manifest["episodes"], exists=True)
    if root.is_dir():
        others = [e.name for e in os.scandir(root) if not _is_leftover(e)]
        if others:
            raise _fail(
                root,
                f"the folder is not empty and is not a dataset (no {MANIFEST_NAME}; it holds "
                f"{', '.join(sorted(others)[:3])}{', ...' if len(others) > 3 else ''}); choose a new folder",
            )
    return DatasetWriter(root, header, [], exists=False)


# --- summary ------------------------------------------------------------------------------------
def _stats(values: list[float]) -> dict:
    if not values:
        return {"mean": None, "min": None, "max": None}
    return {"mean": float(np.mean(values)), "min": float(np.min(values)), "max": float(np.max(values))}


def episode_seconds(episode: Episode, fps: float) -> float:
    """An episode's duration: its first to its last timestamp plus one nominal frame interval, so that
    a uniformly sampled episode of T frames lasts T / ``fps`` (0 without frames)."""
    t = episode.timestamps
    return float(t[-1] - t[0] + 1.0 / fps) if episode.frames else 0.0


def summarize(dataset: Dataset) -> dict:
    """Counts and durations of a dataset: per subject, and per action over label segments.

    A segment is a run of equal labels; its duration in seconds runs from its first frame's
    timestamp to the next segment's first (one nominal frame interval past its last frame at
    the end of an episode), so a uniformly sampled segment of F frames lasts F / fps.
    """
    names = {v: k for k, v in dataset.labels.items()}
    dt = 1.0 / dataset.fps
    subjects: dict[str, dict] = {}
    actions: dict[int, dict] = {label: {"frames": [], "seconds": [], "episodes": set()} for label in names}
    total_frames, total_seconds = 0, 0.0
    for number, episode in enumerate(dataset.episodes):
        t = episode.timestamps
        seconds = episode_seconds(episode, dataset.fps)
        s = subjects.setdefault(episode.subject, {"episodes": 0, "frames": 0, "seconds": 0.0, "kinds": {}})
        s["episodes"] += 1
        s["frames"] += episode.frames
        s["seconds"] += seconds
        s["kinds"][episode.kind] = s["kinds"].get(episode.kind, 0) + 1
        total_frames += episode.frames
        total_seconds += seconds
        for label, start, stop in episode.segments():
            end = t[stop] if stop < episode.frames else t[stop - 1] + dt
            a = actions.setdefault(label, {"frames": [], "seconds": [], "episodes": set()})
            a["frames"].append(stop - start)
            a["seconds"].append(float(end - t[start]))
            a["episodes"].add(number)
    per_action = []
    for label in sorted(actions):
        a = actions[label]
        per_action.append({
            "label": int(label),
            "action": names.get(label, f"<label {label}>"),
            "episodes": len(a["episodes"]),
            "segments": len(a["frames"]),
            "frames": _stats(a["frames"]),
            "seconds": _stats(a["seconds"]),
        })
    return {
        "path": str(dataset.path),
        "task": dataset.task,
        "graph_hash": dataset.graph_hash,
        "fps": dataset.fps,
        "units": dataset.manifest["units"],
        "frame": dataset.manifest["frame"],
        "joints": dataset.joints,
        "episodes": len(dataset),
        "frames": total_frames,
        "seconds": total_seconds,
        "subjects": {k: subjects[k] for k in sorted(subjects)},
        "actions": per_action,
    }
