"""Model files: a ``torch.save`` of plain tensors plus a JSON header string, never a pickled object.

Layout: ``{"header": str (JSON), "tensors": {name: Tensor}}``, loaded with ``weights_only=True``
(the restricted unpickler that only builds tensors and plain containers). The header holds the
task name, the graph's canonical hash and text, the label vocabulary, the normalisation, the full
config and a SHA-256 digest of the tensors, so a corrupted or foreign file is refused by name,
and the versions of aog-hrc and torch that wrote it (``written_by``, for the record: not checked).
"""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import json
import pickle  # only for its exception class: nothing here unpickles
from pathlib import Path

from .errors import ModelFileError

__all__ = ["ADAPTATION_FORMAT", "ADAPTATION_FORMAT_VERSION", "FORMAT", "FORMAT_VERSION", "load_adaptation",
           "load_adaptor_state", "load_model", "model_header", "read_adaptation", "read_header", "save_adaptation",
           "save_model", "software_versions", "tensor_digest"]

FORMAT = "aog-hrc-predictor"
FORMAT_VERSION = 1
ZIP_MAGIC = b"PK\x03\x04"  # the first bytes of every file torch.save writes (a zip archive)
_REQUIRED = ("task", "graph_hash", "actions", "labels")
ADAPTATION_FORMAT = "aog-hrc-adaptation"  # a person's adapted weights, applied on top of the model they came from
ADAPTATION_FORMAT_VERSION = 1


def tensor_digest(tensors: dict) -> str:
    """``sha256:`` over every tensor's name, dtype, shape and bytes, in name order."""
    import torch

    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().contiguous().cpu()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return "sha256:" + h.hexdigest()


def software_versions() -> dict:
    """``{"aog-hrc": ..., "torch": ...}``: the installed versions, read from the packages' metadata (no import)."""
    from importlib import metadata

    versions = {}
    for name in ("aog-hrc", "torch"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:  # run from a checkout that was never installed
            versions[name] = "unknown"
    return versions


def model_header(graph, model, train_config=None, **extra) -> dict:
    """The header of a model trained for ``graph``: task, graph hash and text, labels, config, normalisation."""
    config = {"model": dataclasses.asdict(model.config)}
    if train_config is not None:
        config["train"] = dataclasses.asdict(train_config)
    header = {
        "task": graph.name,
        "graph_hash": graph.canonical_hash,
        "graph_text": graph.canonical_text,
        "actions": list(graph.actions),
        "labels": dict(graph.labels),
        "config": config,
    }
    header.update(extra)
    return header


def save_model(path, model, header: dict) -> int:
    """Write ``model`` with ``header`` (see :func:`model_header`) to ``path`` atomically; return its size in bytes.

    The format, the config, the number of actions, the normalisation and the tensors' digest
    are added to the header here, so they always describe the tensors written.
    """
    if not isinstance(header, dict):
        raise ModelFileError(f"a model header is a dict (build it with predictor.io.model_header); got {header!r:.60}")
    if not hasattr(model, "config") or not hasattr(model, "num_actions"):
        raise ModelFileError(f"save_model writes a MultiTaskPredictor; got {type(model).__name__}")
    odd = sorted({str(p.dtype) for p in model.parameters()} - {"torch.float32"})
    if odd:  # load_model builds float32 models: a float64 one would come back rounded, and refuse float64 input
        raise ModelFileError(f"save_model writes float32 models; this one holds {', '.join(odd)} weights: save "
                             "model.float() (or a copy of it)")
    missing = [k for k in _REQUIRED if k not in header]
    if missing:
        raise ModelFileError(f"a model header needs {', '.join(_REQUIRED)}; missing {', '.join(missing)} "
                             "(build it with predictor.io.model_header)")
    if len(header["actions"]) != model.num_actions:
        raise ModelFileError(f"the header names {len(header['actions'])} actions but the model has "
                             f"{model.num_actions} outputs")

    tensors = {name: t.detach().cpu().clone() for name, t in model.state_dict().items()}
    full = dict(header)
    full.setdefault("config", {})
    full["config"] = dict(full["config"], model=dataclasses.asdict(model.config))
    full.update(format=FORMAT, format_version=FORMAT_VERSION, num_actions=model.num_actions,
                normalisation=model.normalisation(), tensor_digest=tensor_digest(tensors), written_by=software_versions())
    return _write(path, full, tensors, "the model header")


def _write(path, header: dict, tensors: dict, what: str, state: dict | None = None) -> int:
    """``{"header": JSON text, "tensors": tensors}`` (and ``"state"``: more tensors, when given) to ``path``,
    atomically (temp file, then rename); returns the bytes written."""
    import torch

    from taskgraph.atomic import atomic_path

    try:
        header = json.loads(json.dumps(header))  # as it will read back: keys 9 and 10 become "9" and "10"
        header["header_digest"] = _header_digest(header)
        text = json.dumps(header, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"{what} must be JSON-serialisable: {exc}") from exc
    blob = {"header": text, "tensors": tensors, **({"state": state} if state is not None else {})}
    with atomic_path(path) as tmp:
        try:
            torch.save(blob, tmp)
        except RuntimeError as exc:  # torch reports a write that failed (a full disk) as a RuntimeError
            raise OSError(errno.EIO, f"the write failed, is the disk full? (torch: {str(exc).splitlines()[0]})",
                          str(path)) from None
        return tmp.stat().st_size


def _header_digest(header: dict) -> str:
    """``sha256:`` over the header's JSON text (sorted keys), less its own ``header_digest``: the zip
    archive checks no CRC on reading, so without it a flipped byte in the header (a rate, an action's
    name) would load as written."""
    text = json.dumps({k: v for k, v in header.items() if k != "header_digest"}, sort_keys=True)
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()


@dataclasses.dataclass(frozen=True)
class _Kind:
    """What a file read by :func:`_read` should be, for its checks and messages."""

    format_name: str  # the header's "format"
    version: int
    name: str  # in messages: "predictor model file"
    short: str  # "model": "no such model file"
    writer: str  # what writes one
    redo: str  # how to get a good one, as a sentence

    @property
    def redo_clause(self) -> str:
        """``redo`` to follow a semicolon: its first letter in lower case."""
        return self.redo[0].lower() + self.redo[1:]


_MODEL = _Kind(FORMAT, FORMAT_VERSION, "predictor model file", "model", "'aog train'", "Retrain it with 'aog train'")


def _read(path: Path, kind: _Kind = _MODEL) -> tuple[dict, dict, dict | None]:
    """The header, the tensors and the optional ``"state"`` section (tensors, checked against the
    header's ``state_digest``) of a file :func:`_write` wrote, each refusal naming the file."""
    import torch

    what, by = kind.name, kind.writer
    if path.is_dir():
        raise ModelFileError(f"{path}: error: is a folder, not a {kind.short} file (give the file {by} wrote)")
    if not path.is_file():
        raise ModelFileError(f"{path}: error: no such {kind.short} file (write one with {by})")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic != ZIP_MAGIC:  # torch.save writes a zip archive; torch would try it as a legacy pickle
        raise ModelFileError(f"{path}: error: not a readable {what}: a {kind.short} file is a zip archive "
                             f"(it starts with {ZIP_MAGIC!r}) and this one starts with {magic!r}. "
                             f"Pass the file written by {by}.")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:  # weights_only met something other than tensors and plain data
        raise ModelFileError(f"{path}: error: refused: the file holds Python objects, not only tensors and a "
                             f"header, and loading those could run code. A file written by {by} holds "
                             f"none; {kind.redo_clause}.") from exc
    except Exception as exc:  # a truncated or damaged archive
        raise ModelFileError(f"{path}: error: not a readable {what}; it may be truncated or "
                             f"corrupted ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}). "
                             f"{kind.redo} or copy it again.") from exc
    if not isinstance(blob, dict) or not isinstance(blob.get("header"), str) or not isinstance(blob.get("tensors"),
                                                                                               dict):
        raise ModelFileError(f"{path}: error: not a {what} (expected a header and tensors; "
                             f"was it written by {by}?)")
    try:
        header = json.loads(blob["header"])
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"{path}: error: the header is not valid JSON ({exc}); the file is corrupted") from exc
    if isinstance(header, dict) and "header_digest" in header and header["header_digest"] != _header_digest(header):
        raise ModelFileError(f"{path}: error: the header does not match its digest; the file is corrupted. "
                             f"{kind.redo} or copy it again.")  # (files written before the digest have none)
    found = header.get("format") if isinstance(header, dict) else None
    if found != kind.format_name:
        hint = ""
        if found == FORMAT:
            hint = ": it is a predictor model (give it to --model)"
        elif found == ADAPTATION_FORMAT:
            hint = (": it holds a person's adapted weights (aog progress --save-adapted), which go with the model "
                    "they were adapted from (--adapted of aog progress and aog evaluate)")
        raise ModelFileError(f"{path}: error: not a {what} (format {found!r}, expected {kind.format_name!r}){hint}")
    if header.get("format_version") != kind.version:
        raise ModelFileError(f"{path}: error: {what} format version {header.get('format_version')!r} is not "
                             f"supported (this version reads {kind.version}); {kind.redo_clause}")
    if any(not hasattr(t, "shape") for t in blob["tensors"].values()):
        raise ModelFileError(f"{path}: error: the tensors section holds something other than tensors")
    state = blob.get("state")
    if state is not None and (not isinstance(state, dict) or any(not hasattr(t, "shape") for t in state.values())):
        raise ModelFileError(f"{path}: error: the state section holds something other than tensors")
    if (state is None) != ("state_digest" not in header):
        raise ModelFileError(f"{path}: error: the header and the file disagree on whether it holds an adaptor state; "
                             f"the file is corrupted. {kind.redo} or copy it again.")
    if tensor_digest(blob["tensors"]) != header.get("tensor_digest") or (
            state is not None and tensor_digest(state) != header.get("state_digest")):
        raise ModelFileError(f"{path}: error: the weights do not match the digest in the header; the file is "
                             f"corrupted. {kind.redo} or copy it again.")
    return header, blob["tensors"], state


_ADAPTATION = _Kind(ADAPTATION_FORMAT, ADAPTATION_FORMAT_VERSION, "file of adapted weights", "weights",
                    "'aog progress --save-adapted'", "Adapt again with 'aog progress --save-adapted'")


def save_adaptation(path, adaptor, model_header: dict, *, which: str = "average", state: bool = True,
                    **extra) -> int:
    """Write the weights ``adaptor`` has adapted (a person's, after a stream) to ``path``, atomically; return
    the file's size in bytes.

    Only the adapted tensors are written (:attr:`~predictor.adapt.Adaptor.changed`), with a header
    naming the model they were adapted from (its task, graph hash and tensor digest, from
    ``model_header``, the header :func:`load_model` returned), the method and the counts of updates.
    ``which``: ``"average"`` (default), each weight's mean over the stream's updates, and those of
    the sessions it carried on from (:meth:`~predictor.adapt.Adaptor.averaged`); ``"last"``, the weights as the stream left them,
    which fit its last minutes. On later episodes of four synthetic people, through two models, the
    average was within 10 % of the last weights where those did well, and 32 % better where the
    stream's end had led them astray (see the README).
    A later stream can start from these weights (:func:`load_adaptation`, ``make_adaptor(...,
    start=weights)``) with the adaptor's own state afresh, like a reset between episodes.
    With ``state`` (default), the file also holds where the stream left the adaptor
    (:meth:`~predictor.adapt.Adaptor.state`: the last weights, NRLS-PAA's P or Adam's moments, the
    sums behind the mean), so a later stream can carry on from there (:func:`load_adaptor_state`,
    ``make_adaptor(..., resume=state)``). P is most of the file: with the 192 neuron blocks of
    W_hh it is 3.1 MB of the file's 3.3, and its dense P 302 MB.
    """
    names = sorted(getattr(adaptor, "changed", ()))
    if not names:
        raise ModelFileError(f"{getattr(adaptor, 'name', type(adaptor).__name__)} adapts no weight: there is "
                             "nothing to save (adapt with nrls, rls, sgd or adam)")
    missing = [k for k in ("task", "graph_hash", "tensor_digest") if k not in model_header]
    if missing:
        raise ModelFileError(f"save_adaptation needs the header of the model file the weights were adapted from "
                             f"(load_model's); this one lacks {', '.join(missing)}")
    if which == "average":
        tensors = {name: t.detach().cpu().clone() for name, t in adaptor.averaged().items()}
    elif which == "last":
        state = adaptor.model.state_dict()
        tensors = {name: state[name].detach().cpu().clone() for name in names}
    else:
        raise ModelFileError(f"which must be 'average' or 'last'; got {which!r}")
    header = {"format": ADAPTATION_FORMAT, "format_version": ADAPTATION_FORMAT_VERSION, "weights": which,
              "task": model_header["task"], "graph_hash": model_header["graph_hash"],
              "model_digest": model_header["tensor_digest"], "adaptor": adaptor.describe(),
              "updates": int(adaptor.updates), "skipped": int(adaptor.skipped),
              "tensor_digest": tensor_digest(tensors), "written_by": software_versions()}
    section = None
    if state and not adaptor.is_static:  # nothing to carry on from without adaptation
        left = adaptor.state()
        section = {**{f"weight {n}": t for n, t in left.weights.items()},
                   **{f"sum {n}": t for n, t in left.sums.items()}, **{f"own {k}": t for k, t in left.tensors.items()}}
        header["state"] = {"layout": left.layout, "counters": left.counters, "summed": left.summed}
        header["state_digest"] = tensor_digest(section)
    clash = sorted(set(extra) & set(header))
    if clash:
        raise ModelFileError(f"save_adaptation's extra fields may not replace its own: {', '.join(clash)}")
    header.update(extra)
    return _write(path, header, tensors, "the header of adapted weights", section)


def load_adaptation(path, model_header: dict, model_path="the model") -> tuple[dict, dict]:
    """Read a file of :func:`save_adaptation` made from the model whose header is ``model_header``.

    Returns ``(weights, header)``: ``weights`` ``{name: Tensor}`` for ``make_adaptor(..., start=weights)``
    (``OnlinePipeline(adapt_options={"start": weights})``). Raises :class:`ModelFileError` for a
    missing, truncated or corrupted file, and for weights adapted from another model.
    """
    return read_adaptation(path, model_header, model_path)[:2]


def read_adaptation(path, model_header: dict, model_path="the model") -> tuple:
    """``(weights, header, state)`` of a file of :func:`save_adaptation`, read once: what
    :func:`load_adaptation` and :func:`load_adaptor_state` give, refused as they refuse."""
    path = Path(path)
    header, tensors, section = _read(path, _ADAPTATION)
    _check_adapted_from(path, header, model_header, model_path)
    return tensors, header, _state_of(path, header, section)


def _check_adapted_from(path, header: dict, model_header: dict, model_path) -> None:
    if header.get("model_digest") != model_header.get("tensor_digest"):
        raise ModelFileError(
            f"{path}: error: these weights were adapted from another model (task {header.get('task')!r}, weights "
            f"{str(header.get('model_digest'))[:19]}...) than {model_path} (task {model_header.get('task')!r}, "
            f"weights {str(model_header.get('tensor_digest'))[:19]}...): give the model they were adapted from"
        )


def load_adaptor_state(path, model_header: dict, model_path="the model"):
    """Where the stream that wrote ``path`` (:func:`save_adaptation`) left its adaptor, for
    :meth:`~predictor.adapt.Adaptor.resume` (``make_adaptor(..., resume=state)``,
    ``OnlinePipeline(adapt_options={"resume": state})``): an :class:`~predictor.adapt.AdaptorState`,
    or None for a file written without one. Refused like :func:`load_adaptation`."""
    return read_adaptation(path, model_header, model_path)[2]


def _state_of(path, header: dict, section: dict | None):
    """The AdaptorState of a file's state section (None without one), checked against its header."""
    from .adapt.base import AdaptorState

    meta = header.get("state")
    if section is None:
        return None
    if not (isinstance(meta, dict) and isinstance(meta.get("layout"), dict) and isinstance(meta.get("counters"), dict)):
        raise ModelFileError(f"{path}: error: the header's adaptor state is not what save_adaptation writes; the "
                             "file is corrupted")
    parts: dict = {"weight": {}, "sum": {}, "own": {}}
    for key, t in section.items():
        kind, _, name = key.partition(" ")
        if kind not in parts or not name:
            raise ModelFileError(f"{path}: error: the state section holds {key!r}, which save_adaptation never "
                                 "writes; the file is corrupted")
        parts[kind][name] = t
    return AdaptorState(layout=meta["layout"], weights=parts["weight"], tensors=parts["own"],
                        counters=meta["counters"], sums=parts["sum"], summed=meta.get("summed"))


def same_frame_rate(a: float, b: float) -> bool:
    """Whether two frame rates are one (within 1 %: a recording's own jitter)."""
    import math

    return math.isclose(float(a), float(b), rel_tol=0.01)


def check_frame_rate(header: dict, fps: float, source, model_path) -> None:
    """Refuse data recorded at another frame rate than the model was trained on (the header's ``fps``).

    The history and the horizon are counted in frames, so at another rate they cover other lengths of
    time and the velocities another scale. A model whose header has no ``fps`` is not checked.
    """
    trained = header.get("fps")
    if trained is None or same_frame_rate(fps, trained):
        return
    raise ModelFileError(
        f"{source}: error: recorded at {fps:g} Hz, but {model_path} was trained on {float(trained):g} Hz data: "
        f"its history and horizon, counted in frames, would cover other lengths of time. Record (or resample) the "
        f"data at {float(trained):g} Hz, or train a model on it"
    )


def read_header(path) -> dict:
    """The header of a model file, checked like :func:`load_model` does but without building the model."""
    return _read(Path(path))[0]


def load_model(path, graph=None):
    """Load a model file written by :func:`save_model`.

    Parameters
    ----------
    path : path-like
    graph : taskgraph.AndOrGraph, optional
        When given, the model must have been trained for this graph (same canonical hash).

    Returns
    -------
    (MultiTaskPredictor, dict)
        The model in eval mode and its header; ``model.frame_rate`` is the header's ``fps``
        (None when it has none).

    Raises
    ------
    ModelFileError
        Missing, truncated or corrupted file, a digest mismatch, or a model for another graph.
    """
    from .config import config_from_dict
    from .errors import PredictorError
    from .model import MultiTaskPredictor

    import taskgraph as tg

    if graph is not None and not isinstance(graph, tg.AndOrGraph):
        raise ModelFileError(f"load_model's graph must be a task graph (taskgraph.load(path)); got "
                             f"{type(graph).__name__} {graph!r:.60}")
    path = Path(path)
    header, tensors, _ = _read(path)
    if graph is not None and header.get("graph_hash") not in graph.accepted_hashes:
        raise ModelFileError(
            f"{path}: error: this model was trained for task {header.get('task')!r} (graph "
            f"{str(header.get('graph_hash'))[:19]}...), not for task {graph.name!r} (graph "
            f"{graph.canonical_hash[:19]}...). Train a model for this task with 'aog train'."
        )
    try:
        config, _ = config_from_dict({"model": header["config"]["model"]})
        model = MultiTaskPredictor(config, int(header["num_actions"]))
        model.load_state_dict(tensors, strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError, PredictorError) as exc:
        raise ModelFileError(f"{path}: error: the header's config does not match its tensors ({exc})") from exc
    model.eval()
    fps = header.get("fps")  # the rate the model counts time in: OnlinePipeline's default
    model.frame_rate = float(fps) if isinstance(fps, (int, float)) and not isinstance(fps, bool) and fps > 0 else None
    return model, header
