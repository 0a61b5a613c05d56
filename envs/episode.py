"""One recorded or synthesised demonstration episode, in memory.

This is the unit that every package exchanges: the dataset format stores episodes,
the synthetic subjects and importers produce them, the environment streams them and
the predictor trains on them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Episode", "EpisodeError", "KINDS"]

KINDS = ("task", "action")


class EpisodeError(ValueError):
    """An episode's arrays are missing, mis-shaped or inconsistent. The CLI maps it to exit 2."""

    exit_code = 2


@dataclass
class Episode:
    """A demonstration: T frames of J joints.

    Attributes
    ----------
    positions : float32 array (T, J, 3)
        Joint positions in metres, in the dataset's coordinate frame. Rows where
        ``valid`` is false may hold anything (NaN included).
    labels : int64 array (T,)
        Per-frame action label (the task's integer labels, not class indices).
    valid : bool array (T,)
        False where the sensor lost the joint.
    timestamps : float64 array (T,)
        Seconds, strictly increasing.
    subject, session, kind, source : str
        Who, which sitting, ``"task"`` (a whole execution) or ``"action"`` (one action's
        clip), and where it came from (``"synthetic:NAME"``, ``"kinect:FILE#split/i"``, ...).
    """

    positions: np.ndarray
    labels: np.ndarray
    valid: np.ndarray
    timestamps: np.ndarray
    subject: str = "unknown"
    session: str = "0"
    kind: str = "task"
    source: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.positions = np.asarray(self.positions, dtype=np.float32)
        labels = np.asarray(self.labels)
        if labels.dtype.kind == "f":  # 3.0 from a CSV is label 3; 0.9 is no label (the cast would truncate it)
            odd = np.flatnonzero(~np.isfinite(labels) | (labels != np.round(labels)))
            if odd.size:
                raise EpisodeError(f"labels must be whole numbers; got {float(labels[odd[0]])!r} at frame {int(odd[0])}")
        elif labels.dtype.kind not in "iu":
            raise EpisodeError(f"labels must be integers; got an array of {labels.dtype}")
        elif labels.dtype.kind == "u" and labels.size and labels.max() > np.iinfo(np.int64).max:  # the cast wraps
            odd = int(np.argmax(labels > np.iinfo(np.int64).max))
            raise EpisodeError(f"labels must be integers below 2**63; got {int(labels[odd])} at frame {odd}")
        self.labels = labels.astype(np.int64)
        self.valid = np.asarray(self.valid, dtype=bool)
        self.timestamps = np.asarray(self.timestamps, dtype=np.float64)
        if self.positions.ndim == 2 and self.positions.shape[-1] == 3:
            self.positions = self.positions[:, None, :]  # (T, 3) -> (T, 1, 3): one joint
        if self.positions.ndim != 3 or self.positions.shape[-1] != 3:
            raise EpisodeError(f"positions must be (T, J, 3); got {self.positions.shape}")
        frames = self.positions.shape[0]
        for name in ("labels", "valid", "timestamps"):
            arr = getattr(self, name)
            if arr.shape != (frames,):
                raise EpisodeError(f"{name} must be ({frames},) to match positions {self.positions.shape}; got {arr.shape}")
        if self.kind not in KINDS:
            raise EpisodeError(f"kind must be one of {KINDS}; got {self.kind!r}")

    @property
    def frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def duration(self) -> float:
        return float(self.timestamps[-1] - self.timestamps[0]) if self.frames > 1 else 0.0

    def clips(self) -> list[Episode]:
        """The episode cut into one ``"action"`` episode per run of equal labels.

        That is the public dataset's format (one clip per action); a clip's ``meta`` holds its
        first frame in this episode under ``"start"``.
        """
        return [Episode(self.positions[a:b], self.labels[a:b], self.valid[a:b], self.timestamps[a:b],
                        subject=self.subject, session=self.session, kind="action",
                        source=f"{self.source}#{a}:{b}", meta={"start": a})
                for _, a, b in self.segments()]

    def segments(self) -> list[tuple[int, int, int]]:
        """Runs of equal labels as ``(label, start, stop)`` with ``stop`` exclusive."""
        if self.frames == 0:
            return []
        change = np.flatnonzero(np.diff(self.labels)) + 1
        starts = np.concatenate([[0], change])
        stops = np.concatenate([change, [self.frames]])
        return [(int(self.labels[a]), int(a), int(b)) for a, b in zip(starts, stops)]
