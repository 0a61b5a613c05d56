"""Configuration of the predictor (model and windows) and of its offline training.

Both are plain dataclasses. ``load_config`` reads a YAML file whose keys are either flat
(``lr: 0.005``) or grouped (``model: {...}``, ``train: {...}``); command-line flags override
the file, and the resolved configuration is saved next to every trained model.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ConfigError

__all__ = ["MAX_SEED", "AugmentConfig", "PredictorConfig", "TrainConfig", "check_threads", "config_from_dict",
           "config_to_dict", "load_config", "load_yaml", "usable_cpus"]

SCORES = ("dot", "general", "cosine")
MODES = ("multi", "intention", "trajectory")
OUTPUTS = ("velocity", "position")
INPUT_FRAMES = ("absolute", "relative")
L2_UNITS = ("relative", "cm2")
SCHEDULES = ("none", "plateau", "cosine")
COMPILE_MODES = ("auto", "on", "off")
MAX_SEED = 2**63 - 1  # torch.manual_seed takes a 64-bit integer; the CLI's --seed has the same bound


def check_threads(threads: int) -> None:
    """Refuse more torch threads than the CPUs this process may use: torch crashes or stalls the machine on
    far more. Checked where the threads are set, not in :class:`TrainConfig`, so that a config saved on a
    bigger machine still loads (and a --threads flag can override it)."""
    cpus = usable_cpus()
    if threads > cpus:
        raise ConfigError(f"threads must be at most {cpus}, the CPUs this process may use (0: torch's default); "
                          f"got {threads}")


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one, else the CPU count)."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


#: Upper bounds of the model's sizes: 1024 GRU units are 2 x 3 M weights, 16 times the paper's
#: 64; 1000 frames are 50 s at 20 Hz.
SIZE_LIMITS = {"n_history": 1000, "horizon": 1000, "hidden": 1024, "classifier_hidden": 1024}
#: Upper bound of the augmentation's distances (m): the online pipeline's reach (MAX_REACH_M).
MAX_AUGMENT_M = 10.0


@dataclass
class PredictorConfig:
    """The model and the windows it reads. Defaults follow the paper (Sec. IV-A)."""

    n_history: int = 20  # n: observed frames per window (paper: 20 at 20 Hz = 1 s)
    horizon: int = 10  # m (H): predicted frames (paper: 10 = 0.5 s)
    hidden: int = 64  # D: GRU units of the encoder and of the decoder (paper: 64)
    classifier_hidden: int = 64  # first fully connected layer of the intention head (paper: 64)
    score: str = "general"  # Luong attention score between decoder and encoder states: dot | general | cosine
    mode: str = "multi"  # multi (the paper's model) | intention (encoder+classifier) | trajectory (encoder+decoder)
    gamma: float = 0.5  # loss = gamma * CE + (1 - gamma) * L2 (paper: 0.5); multi mode only
    output: str = "velocity"  # decoder emits per-frame velocities integrated from the last position, or positions
    input_frame: str = "absolute"  # positions as observed, or relative to the last observed position
    l2_units: str = "cm2"  # L2 in cm^2 (the metric's unit), or divided by the hold-still MSE (dimensionless)
    min_history: int = 10  # a window needs this many real frames; the rest of n is padded and masked
    n_features: int = 6  # F: x, y, z position (m) and velocity (m per frame) of the wrist

    def __post_init__(self) -> None:
        _check_choice("score", self.score, SCORES)
        _check_choice("mode", self.mode, MODES)
        _check_choice("output", self.output, OUTPUTS)
        _check_choice("input_frame", self.input_frame, INPUT_FRAMES)
        _check_choice("l2_units", self.l2_units, L2_UNITS)
        for name in ("n_history", "horizon", "hidden", "classifier_hidden", "min_history"):
            _check_positive_int(name, getattr(self, name))
            if getattr(self, name) > SIZE_LIMITS.get(name, math.inf):  # else the first tensor fails to allocate
                raise ConfigError(f"{name} must be at most {SIZE_LIMITS[name]} (the paper's is "
                                  f"{getattr(PredictorConfig, name)}); got {getattr(self, name)}")
        if self.min_history > self.n_history:
            raise ConfigError(f"min_history must be <= n_history ({self.n_history}); got {self.min_history}")
        if not (_is_real(self.gamma) and 0.0 < self.gamma < 1.0):
            raise ConfigError(f"gamma must be in (0, 1) (the paper uses 0.5); got {self.gamma!r}")
        self.gamma = float(self.gamma)  # a numpy scalar too: the header is JSON
        if not _is_int(self.n_features) or self.n_features != 6:
            raise ConfigError(f"n_features must be 6 (position and velocity of one joint); got {self.n_features!r}")


@dataclass
class AugmentConfig:
    """Random perturbations of training episodes, drawn afresh every epoch.

    On by default: trained on one synthetic subject and tested on four others, these settings cut
    the new people's MSE about threefold (see the predictor's notes); they cost some accuracy
    on the training person's own held-out data. ``bench/new_person.py`` measures them: a 5 degree
    rotation and arc bulges scaled by up to 70 % (instead of 10 degrees and 30 %) raised the clip
    accuracy of the slow, wide-arcing subject ``careful`` from 0.875 to 0.907 and of ``shaky``
    from 0.899 to 0.918 (the reaches to neighbouring items are what a new person confuses:
    rotating a whole episode by 10 degrees turns one item's reach direction into the next one's).
    Mirroring the sideways bend of 30 % of the reaches (``arc_mirror``, lift kept) with turns of up
    to 30 instead of 60 degrees was chosen on seed 0 (lefty, whose arcs bend the other way, 0.876 ->
    0.944; the others within a point); on held-out seeds 1-4 the mean clip accuracy went from
    0.959 / 0.888 / 0.895 / 0.913 to 0.972 / 0.891 / 0.950 / 0.898 for brisk / careful / lefty /
    shaky. Turning by up to 180 degrees instead, which also turns lifts into dips, lowered every subject.

    ``noise_m`` (off by default) adds a tracker's jitter: per episode a level drawn uniformly in
    ``[0, noise_m]``, AR(1) in time with ``noise_correlation``. It is for a sensor noisier than the
    demonstrations' (what costs ``shaky`` most: with ``steady``'s 0.8 mm jitter instead of its
    2 mm, a model of steady reads its clips at 0.968 instead of 0.908). With 2 mm, chosen over
    1.5 and 3 mm on seeds 0 and 5-7, the clip accuracy on held-out seeds 1-4 went from 0.986 /
    0.904 / 0.945 / 0.913 to 0.972 / 0.889 / 0.935 / 0.951 for brisk / careful / lefty / shaky
    (MSE 2.99 / 1.20 / 2.47 / 2.71 -> 3.19 / 1.41 / 2.92 / 2.03 cm^2), and actor A's valid split
    from 0.983 / 2.35 to 0.986 / 2.23 cm^2. On whole-task streams of the four new people
    (demo-sized models, seeds 1-3) the graph-decoded accuracy fell from 0.874 to 0.861 (shaky
    0.888 -> 0.898, the others lower), so it stays off unless the sensor is known to be noisy.
    """

    enabled: bool = True
    rotate_deg: float = 5.0  # rotation about a random axis through the episode's first position
    translate_m: float = 0.15  # shift of the whole episode, uniform in a ball of this radius (where one sits)
    scale: float = 0.20  # isotropic scaling about the first position by a factor in [1-s, 1+s] (body size)
    time_warp: float = 0.50  # replay speed factor in [1-w, 1+w] (linear resampling): slow and brisk people
    noise_m: float = 0.0  # sensor jitter: per episode a level uniform in [0, noise_m] (metres), AR(1) in time
    noise_correlation: float = 0.7  # frame-to-frame correlation of that jitter (a tracker's smoothing)
    arc_mirror: float = 0.3  # probability that an action's path bends to the other side (handedness), lift kept
    arc_rotate_deg: float = 30.0  # each action's path turns about its start-to-end chord by up to this angle
    arc_scale: float = 0.70  # and its bulge away from the chord scales by a factor in [1-a, 1+a]
    arc_min_m: float = 0.05  # only actions whose chord is at least this long (reaches, not strokes in place)
    place_jitter_m: float = 0.03  # each action's end point moves by N(0, this) per axis (items placed elsewhere)
    up: tuple = (0.0, 1.0, 0.0)  # the vertical of the data's frame (Kinect camera: y up), for arc_mirror
    valid: bool = False  # also validate on one fixed perturbed copy of each held-out episode

    def __post_init__(self) -> None:
        for name in ("enabled", "valid"):
            value = getattr(self, name)
            if not isinstance(value, bool):
                raise ConfigError(f"augment.{name} must be true or false; got {value!r}")
        for name in ("rotate_deg", "translate_m", "scale", "time_warp", "noise_m", "arc_mirror", "arc_rotate_deg",
                     "arc_scale", "arc_min_m", "place_jitter_m"):
            value = getattr(self, name)
            if not _is_number(value) or value < 0:
                raise ConfigError(f"augment.{name} must be a number >= 0; got {value!r}")
            if name.endswith("_m") and value > MAX_AUGMENT_M:  # past it, positions overflow or leave the reach
                raise ConfigError(f"augment.{name} is a distance in metres, at most {MAX_AUGMENT_M:g}; got {value!r}")
            if name.endswith("_deg") and value > 180:
                raise ConfigError(f"augment.{name} is an angle in degrees, at most 180; got {value!r}")
        if self.arc_mirror > 1:
            raise ConfigError(f"augment.arc_mirror is a probability in [0, 1]; got {self.arc_mirror!r}")
        if not _is_number(self.noise_correlation) or not 0 <= self.noise_correlation < 1:
            raise ConfigError(f"augment.noise_correlation must be a number in [0, 1); got {self.noise_correlation!r}")
        up = self.up
        sequence = hasattr(up, "__len__") and not isinstance(up, (str, bytes, dict))  # a list, tuple or array
        if not (sequence and len(up) == 3 and all(_is_real(v) for v in up) and any(up)):
            raise ConfigError(f"augment.up must be 3 finite numbers, not all 0 (e.g. [0, 1, 0]); got {self.up!r}")
        if not 1e-6 <= math.hypot(*(float(v) for v in up)) <= 1e6:  # its dot products would overflow or divide by 0
            raise ConfigError(f"augment.up is a direction: its length must be in [1e-6, 1e6] (e.g. [0, 1, 0]); "
                              f"got {self.up!r}")
        self.up = tuple(float(v) for v in up)
        if self.scale >= 1 or self.time_warp >= 1 or self.arc_scale >= 1:
            raise ConfigError(f"augment.scale, augment.time_warp and augment.arc_scale must be < 1; got "
                              f"{self.scale}, {self.time_warp}, {self.arc_scale}")


@dataclass
class TrainConfig:
    """Offline training. Adam, lr 0.01 and batch 128 are the paper's; the rest are additions that helped.

    ``ema_decay``: the model validated each epoch, kept at the best epoch and returned is a moving
    average of the weights, ``e <- d e + (1 - d) w`` after every step (d = 0.995: about the last 200
    batches; a shorter memory over the first few hundred steps, see ``predictor.train``), not the
    last step's weights. Chosen over 0.998 on ``bench/new_person.py`` seed 0 (mean clip accuracy
    over the four new people 0.926 -> 0.94; 0.998 gave 0.937). On seeds 1-4 the clip accuracy went
    from 0.982 / 0.896 / 0.940 / 0.908 to 0.986 / 0.904 / 0.945 / 0.913 for brisk / careful / lefty
    / shaky and the MSE from 3.17 / 1.23 / 2.63 / 2.79 to 2.99 / 1.20 / 2.47 / 2.71 cm^2; on actor
    A's valid split from 0.980 / 2.61 to 0.983 / 2.35 cm^2. On whole-task streams of the four new
    people (demo-sized models, training seeds 1-3) the raw per-frame accuracy rose from 0.819 to
    0.833 and the graph-decoded one from 0.870 to 0.874. NRLS-PAA then cuts less of the error, since
    there is less to cut: on lefty, 8 episodes, with neuron blocks, the adapted error was the same
    (5.84 against 5.86 cm^2, three models each) from a lower unadapted one (7.46 against 7.71). No
    measurable cost in time. Label smoothing (0.1), dropout in the classifier (0.2) and white
    sensor noise (a fixed 1.5 mm, before ``augment.noise_m`` drew a level per episode) were within
    the seed-to-seed spread, or worse for careful.
    """

    lr: float = 0.01  # Adam learning rate (paper)
    batch_size: int = 128  # (paper)
    epochs: int = 20  # upper bound (keeps actor A training near a minute on 2 cores); early stopping may end sooner
    patience: int = 6  # epochs without a better validation loss before stopping
    schedule: str = "plateau"  # learning-rate schedule: none | plateau (halve after 3 flat epochs) | cosine
    grad_clip: float = 1.0  # global gradient-norm clip; 0 disables (GRUs trained at lr 0.01 spike without it)
    weight_decay: float = 0.0
    ema_decay: float = 0.995  # validate and keep a moving average of the weights (see above); 0: the last ones
    valid_fraction: float = 0.2  # held-out share of episodes when no validation set is given
    seed: int = 0
    threads: int = 0  # torch threads; 0 leaves torch's default
    max_seconds: float = 0.0  # stop after the batch that ends past this many seconds (then validate); 0: no limit
    compile: str = "auto"  # torch.compile the training step: auto (5000+ batches, a C++ compiler on PATH) | on | off
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def __post_init__(self) -> None:
        if isinstance(self.augment, dict):
            self.augment = _build(AugmentConfig, self.augment, "augment.")
        elif not isinstance(self.augment, AugmentConfig):  # null too: it could be read as "no augmentation"
            raise ConfigError(f"augment must be a mapping of AugmentConfig keys (e.g. {{enabled: false}} to turn it "
                              f"off; leave it out for the defaults); got {self.augment!r}")
        _check_choice("schedule", self.schedule, SCHEDULES)
        if isinstance(self.compile, bool):  # YAML 1.1 reads a bare on / off as a boolean
            self.compile = "on" if self.compile else "off"
        _check_choice("compile", self.compile, COMPILE_MODES)
        for name in ("batch_size", "epochs"):
            _check_positive_int(name, getattr(self, name))
        if not _is_int(self.patience) or self.patience < 0:
            raise ConfigError(f"patience must be an integer >= 0; got {self.patience!r}")
        if not (_is_number(self.lr) and self.lr > 0):
            raise ConfigError(f"lr must be a number > 0 (the paper uses 0.01); got {self.lr!r}")
        if not (_is_number(self.valid_fraction) and 0.0 < self.valid_fraction < 1.0):
            raise ConfigError(f"valid_fraction must be in (0, 1); got {self.valid_fraction!r}")
        for name in ("grad_clip", "weight_decay", "max_seconds"):
            value = getattr(self, name)
            if not _is_number(value) or value < 0:
                raise ConfigError(f"{name} must be a number >= 0; got {value!r}")
        if not (_is_number(self.ema_decay) and 0.0 <= self.ema_decay < 1.0):
            raise ConfigError(f"ema_decay must be in [0, 1) (0 turns the weight average off); got {self.ema_decay!r}")
        for name in ("threads", "seed"):
            value = getattr(self, name)
            if not _is_int(value) or value < 0:
                raise ConfigError(f"{name} must be an integer >= 0; got {value!r}")
        if self.seed > MAX_SEED:
            raise ConfigError(f"seed must be an integer in 0..{MAX_SEED} (2**63 - 1); got {self.seed}")


def _finite(value) -> bool:
    """math.isfinite, False for an integer past the float range (``1`` and 400 zeros) where it raises."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _is_number(value: Any) -> bool:
    """A finite int or float (not a bool, which YAML gives for yes/no)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and _finite(value)


def _is_real(value: Any) -> bool:
    """A finite real number, numpy's scalars included (for the fields that took them before; store float())."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and _finite(value)


def _is_int(value: Any) -> bool:
    """An int, not a bool (YAML's yes/no) nor a float."""
    return isinstance(value, int) and not isinstance(value, bool)


def _check_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"{name} must be one of {', '.join(choices)}; got {value!r}")


def _check_positive_int(name: str, value: Any) -> None:
    if not _is_int(value) or value < 1:
        raise ConfigError(f"{name} must be an integer >= 1; got {value!r}")


def _build(cls, values: dict, prefix: str = ""):
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(str(k) for k in set(values) - names)  # str: YAML keys may be numbers or booleans
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} key(s) {', '.join(prefix + k for k in unknown)}; "
                          f"expected some of: {', '.join(sorted(names))}")
    try:
        return cls(**values)
    except TypeError as exc:
        raise ConfigError(f"{cls.__name__}: {exc}") from exc


def _section(values: dict, name: str) -> dict:
    """A copy of the ``model`` or ``train`` mapping popped from ``values``; absent or empty (null) gives {}."""
    section = values.pop(name, None)
    if section is None:
        return {}
    if not isinstance(section, dict):
        raise ConfigError(f"{name} must be a mapping of keys (e.g. {name}: {{...}}); got {section!r}")
    return dict(section)


def config_from_dict(values: dict | None) -> tuple[PredictorConfig, TrainConfig]:
    """Build both configs from a dict: grouped under ``model`` / ``train``, or flat keys of either."""
    if values is not None and not isinstance(values, dict):
        raise ConfigError(f"a config must be a mapping; got {type(values).__name__}")
    values = dict(values or {})
    model_keys = {f.name for f in dataclasses.fields(PredictorConfig)}
    train_keys = {f.name for f in dataclasses.fields(TrainConfig)}
    model_values = _section(values, "model")
    train_values = _section(values, "train")
    for key, value in values.items():
        if key in model_keys:
            model_values[key] = value
        elif key in train_keys:
            train_values[key] = value
        else:
            raise ConfigError(f"unknown config key {key!r}; expected 'model', 'train' or one of: "
                              f"{', '.join(sorted(model_keys | train_keys))}")
    return _build(PredictorConfig, model_values, "model."), _build(TrainConfig, train_values, "train.")


def config_to_dict(model: PredictorConfig, train: TrainConfig | None = None) -> dict:
    """The resolved configuration as plain data (what is saved beside a model)."""
    out = {"model": dataclasses.asdict(model)}
    if train is not None:
        out["train"] = dataclasses.asdict(train)
    return out


def load_yaml(text: str):
    """``yaml.safe_load`` that also reads ``1e-3`` as a number, and refuses a key given twice.

    PyYAML follows YAML 1.1, whose floats need a dot (``1.0e-3``): plain ``lr: 1e-3`` would be the
    string '1e-3' and be refused as not a number. And it keeps the last of two equal keys, so a
    second ``hidden:`` further down would silently win over the first.
    """
    import re

    import yaml

    class Loader(yaml.SafeLoader):
        def construct_mapping(self, node, deep=False):
            seen = set()
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":  # << *defaults: its keys may be given again here
                    continue
                key = self.construct_object(key_node, deep=True)
                if not isinstance(key, (str, int, float, bool)):
                    continue  # refused later, as a key that is not an option
                if key in seen:
                    raise yaml.constructor.ConstructorError(None, None, f"the key {key!r} is given twice",
                                                            key_node.start_mark)
                seen.add(key)
            return super().construct_mapping(node, deep)

    exponent = re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$")
    Loader.add_implicit_resolver("tag:yaml.org,2002:float", exponent, list("-+0123456789"))
    return yaml.load(text, Loader=Loader)  # a SafeLoader subclass: plain data only, no objects


def load_config(path: str | Path) -> tuple[PredictorConfig, TrainConfig]:
    """Read a YAML config file; a syntax error or an unknown key is a :class:`ConfigError` naming the file."""
    import yaml

    path = Path(path)
    try:
        values = load_yaml(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: error: cannot read the config file: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: error: not UTF-8 text (byte {exc.start}); a config file is YAML text") from exc
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        if mark is None:
            raise ConfigError(f"{path}: error: not valid YAML: {exc}") from exc
        raise ConfigError(f"{path}:{mark.line + 1}:{mark.column + 1}: error: not valid YAML: {exc.problem}") from exc
    if values is not None and not isinstance(values, dict):
        raise ConfigError(f"{path}: error: a config file must be a mapping of keys; got {type(values).__name__}")
    try:
        return config_from_dict(values)
    except ConfigError as exc:
        raise ConfigError(f"{path}: error: {exc}") from exc
