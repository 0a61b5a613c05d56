"""Config validation and YAML files."""

from __future__ import annotations

import pytest

from predictor.config import AugmentConfig, PredictorConfig, TrainConfig, config_from_dict, load_config, load_yaml
from predictor.errors import ConfigError


@pytest.mark.parametrize("kw, message", [
    ({"score": "additive"}, "score must be one of dot, general, cosine; got 'additive'"),
    ({"mode": "both"}, "mode must be one of multi, intention, trajectory"),
    ({"output": "acceleration"}, "output must be one of velocity, position"),
    ({"input_frame": "world"}, "input_frame must be one of absolute, relative"),
    ({"l2_units": "m2"}, "l2_units must be one of relative, cm2"),
    ({"hidden": 0}, "hidden must be an integer >= 1; got 0"),
    ({"n_history": 2.5}, "n_history must be an integer >= 1; got 2.5"),
    ({"min_history": 30}, r"min_history must be <= n_history \(20\); got 30"),
    ({"gamma": 1.0}, r"gamma must be in \(0, 1\)"),
    ({"n_features": 9}, "n_features must be 6"),
])
def test_bad_predictor_config(kw, message):
    with pytest.raises(ConfigError, match=message):
        PredictorConfig(**kw)


@pytest.mark.parametrize("kw, message", [
    ({"lr": 0}, "lr must be a number > 0"),
    ({"batch_size": 0}, "batch_size must be an integer >= 1"),
    ({"epochs": -1}, "epochs must be an integer >= 1"),
    ({"patience": -1}, "patience must be an integer >= 0"),
    ({"schedule": "step"}, "schedule must be one of none, plateau, cosine"),
    ({"valid_fraction": 1.0}, r"valid_fraction must be in \(0, 1\)"),
    ({"grad_clip": -1}, "grad_clip must be a number >= 0"),
    ({"threads": -2}, "threads must be an integer >= 0"),
    ({"max_seconds": float("nan")}, "max_seconds must be a number >= 0; got nan"),
    ({"weight_decay": float("inf")}, "weight_decay must be a number >= 0; got inf"),
    ({"lr": float("nan")}, "lr must be a number > 0"),
    ({"valid_fraction": "half"}, r"valid_fraction must be in \(0, 1\); got 'half'"),
    ({"seed": -1}, "seed must be an integer >= 0; got -1"),
    ({"ema_decay": 1.0}, r"ema_decay must be in \[0, 1\) \(0 turns the weight average off\); got 1.0"),
    ({"ema_decay": True}, r"ema_decay must be in \[0, 1\)"),
    ({"augment": {"noise_m": float("nan")}}, "augment.noise_m must be a number >= 0; got nan"),
    ({"augment": {"noise_correlation": 1.0}}, r"augment.noise_correlation must be a number in \[0, 1\); got 1.0"),
    ({"compile": "yes please"}, "compile must be one of auto, on, off; got 'yes please'"),
    ({"augment": {"scale": 1.5}}, "augment.scale, augment.time_warp and augment.arc_scale must be < 1"),
    ({"augment": {"rotate_deg": -1}}, "augment.rotate_deg must be a number >= 0"),
    ({"augment": {"arc_mirror": 1.5}}, r"augment.arc_mirror is a probability in \[0, 1\]; got 1.5"),
    ({"augment": {"up": [0, 0, 0]}}, "augment.up must be 3 finite numbers, not all 0"),
    ({"augment": {"up": "y"}}, "augment.up must be 3 finite numbers, not all 0"),
    ({"augment": {"spin": 1}}, "unknown AugmentConfig key"),
])
def test_bad_train_config(kw, message):
    with pytest.raises(ConfigError, match=message):
        TrainConfig(**kw)


def test_config_from_dict_accepts_flat_and_grouped_keys():
    model, train = config_from_dict({"hidden": 16, "lr": 0.001, "model": {"score": "dot"},
                                     "train": {"augment": {"enabled": True}}})
    assert model.hidden == 16 and model.score == "dot" and train.lr == 0.001
    assert isinstance(train.augment, AugmentConfig) and train.augment.enabled


def test_config_from_dict_rejects_unknown_keys():
    with pytest.raises(ConfigError, match="unknown config key 'hiden'"):
        config_from_dict({"hiden": 16})
    with pytest.raises(ConfigError, match="unknown PredictorConfig key.*model.depth"):
        config_from_dict({"model": {"depth": 2}})
    with pytest.raises(ConfigError, match="a config must be a mapping"):
        config_from_dict([1, 2])


def test_load_config_file(tmp_path):
    path = tmp_path / "train.yaml"
    path.write_text("model:\n  mode: intention\ntrain:\n  epochs: 3\n")
    model, train = load_config(path)
    assert model.mode == "intention" and train.epochs == 3
    path.write_text("epochs: [\n")
    with pytest.raises(ConfigError, match=f"{path}:2:1: error: not valid YAML: expected the node content"):
        load_config(path)
    path.write_text("model:\n  hidden: 8\ntrain:\n  epochs: 3\nmodel:\n  hidden: 9\n")  # the last would win
    with pytest.raises(ConfigError, match=f"{path}:5:1: error: not valid YAML: the key 'model' is given twice"):
        load_config(path)
    path.write_text("base: &b {epochs: 2}\ntrain:\n  <<: *b\n  epochs: 3\n")  # a merged key may be given again
    with pytest.raises(ConfigError, match="unknown config key .base."):  # read fine; then base is no option
        load_config(path)
    path.write_text("train:\n  epochs: 3\n  lr: 0.1\n  epochs: 4\n")
    with pytest.raises(ConfigError, match=f"{path}:4:3: error: not valid YAML: the key 'epochs' is given twice"):
        load_config(path)
    path.write_text("- 1\n")
    with pytest.raises(ConfigError, match="must be a mapping of keys; got list"):
        load_config(path)
    path.write_text("epochs: 0\n")
    with pytest.raises(ConfigError, match=f"{path}: error: epochs must be an integer >= 1"):
        load_config(path)
    with pytest.raises(ConfigError, match="cannot read the config file"):
        load_config(tmp_path / "missing.yaml")


def test_load_config_reads_exponents_without_a_dot(tmp_path):
    # plain PyYAML (YAML 1.1) reads 1e-3 as the string '1e-3', which the checks refuse as not a number
    path = tmp_path / "train.yaml"
    path.write_text("lr: 1e-3\nweight_decay: 5E-5\ntrain:\n  max_seconds: +1.5e2\n")
    _, train = load_config(path)
    assert (train.lr, train.weight_decay, train.max_seconds) == (1e-3, 5e-5, 150.0)
    assert load_yaml("a: 1e3\nb: 1.0e-2\nc: 2\nd: e5\ne: '1e-3'\nf: 1.5\n") == {
        "a": 1000.0, "b": 0.01, "c": 2, "d": "e5", "e": "1e-3", "f": 1.5}
    path.write_text("epochs: 1e1\n")  # a float where a whole number is needed is still refused
    with pytest.raises(ConfigError, match="epochs must be an integer >= 1; got 10.0"):
        load_config(path)


def test_compile_reads_yaml_s_on_and_off(tmp_path):
    # YAML 1.1 reads a bare on / off as True / False
    path = tmp_path / "train.yaml"
    for text, expected in (("compile: on\n", "on"), ("compile: off\n", "off"), ("compile: auto\n", "auto"),
                           ("compile: 'on'\n", "on")):
        path.write_text(text)
        assert load_config(path)[1].compile == expected, text


# type confusion: a numeric string is not a number, a bool is not a whole number, a list or null is not a mapping
@pytest.mark.parametrize("kw, message", [
    ({"gamma": "0.5"}, r"gamma must be in \(0, 1\) \(the paper uses 0.5\); got '0.5'"),
    ({"gamma": "abc"}, r"gamma must be in \(0, 1\) \(the paper uses 0.5\); got 'abc'"),
    ({"gamma": True}, r"gamma must be in \(0, 1\)"),
    ({"n_features": 6.0}, "n_features must be 6 .*; got 6.0"),
    ({"n_features": True}, "n_features must be 6 .*; got True"),
    ({"horizon": True}, "horizon must be an integer >= 1; got True"),
])
def test_predictor_config_refuses_values_of_the_wrong_type(kw, message):
    with pytest.raises(ConfigError, match=message):
        PredictorConfig(**kw)


@pytest.mark.parametrize("kw, message", [
    ({"augment": 5}, r"augment must be a mapping of AugmentConfig keys \(e.g. \{enabled: false\} .*; got 5"),
    ({"augment": None}, "augment must be a mapping of AugmentConfig keys .*; got None"),
    ({"augment": []}, r"augment must be a mapping of AugmentConfig keys .*; got \[\]"),
    ({"augment": {"enabled": "no"}}, "augment.enabled must be true or false; got 'no'"),
    ({"augment": {"enabled": 0}}, "augment.enabled must be true or false; got 0"),
    ({"augment": {"valid": 1}}, "augment.valid must be true or false; got 1"),
    ({"augment": {"up": [1, 2, "3"]}}, "augment.up must be 3 finite numbers"),
    ({"augment": {"up": "101"}}, "augment.up must be 3 finite numbers"),
    ({"augment": {"up": [True, 1, 0]}}, "augment.up must be 3 finite numbers"),
    ({"augment": {"rotate_deg": "5"}}, "augment.rotate_deg must be a number >= 0; got '5'"),
    ({"patience": True}, "patience must be an integer >= 0; got True"),
    ({"epochs": 2.0}, "epochs must be an integer >= 1; got 2.0"),
    ({"lr": "0.01"}, "lr must be a number > 0 .*; got '0.01'"),
    ({"seed": True}, "seed must be an integer >= 0; got True"),
    ({"seed": 2**63}, r"seed must be an integer in 0..9223372036854775807 \(2\*\*63 - 1\); got 9223372036854775808"),
    ({"seed": 2**64}, "seed must be an integer in 0..9223372036854775807"),
    ({"threads": 2.0}, "threads must be an integer >= 0; got 2.0"),
])
def test_train_config_refuses_values_of_the_wrong_type(kw, message):
    with pytest.raises(ConfigError, match=message):
        TrainConfig(**kw)


def test_train_config_bounds_are_inclusive():
    from predictor.config import MAX_SEED, usable_cpus

    train = TrainConfig(seed=MAX_SEED, threads=usable_cpus(), augment=AugmentConfig(enabled=False, up=[0, 0, 1.5]))
    assert train.seed == 2**63 - 1 and not train.augment.enabled and train.augment.up == (0.0, 0.0, 1.5)
    # the CPU bound is the machine's, checked where the threads are set: a config saved elsewhere still loads
    assert TrainConfig(threads=usable_cpus() + 1).threads == usable_cpus() + 1
    from predictor.config import check_threads

    check_threads(usable_cpus())
    with pytest.raises(ConfigError, match=f"threads must be at most {usable_cpus()}, the CPUs this process may use"):
        check_threads(usable_cpus() + 1)


def test_usable_cpus_follows_the_affinity_mask(monkeypatch):
    import os

    from predictor.config import usable_cpus

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 3, 5}, raising=False)
    assert usable_cpus() == 3
    monkeypatch.delattr(os, "sched_getaffinity", raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 7)
    assert usable_cpus() == 7


@pytest.mark.parametrize("values, message", [
    ({"model": 5}, r"model must be a mapping of keys \(e.g. model: \{...\}\); got 5"),
    ({"model": "abc"}, "model must be a mapping of keys .*; got 'abc'"),
    ({"train": [1, 2]}, r"train must be a mapping of keys .*; got \[1, 2\]"),
    ({"model": {1: 2}}, "unknown PredictorConfig key.*model.1"),
    ({"train": {"augment": {True: 1}}}, "unknown AugmentConfig key.*augment.True"),
])
def test_config_from_dict_refuses_sections_that_are_not_mappings(values, message):
    with pytest.raises(ConfigError, match=message):
        config_from_dict(values)


def test_config_from_dict_reads_an_empty_section_as_the_defaults():
    # `model:` with every key commented out is YAML null: nothing to override (unlike `augment: null`, which
    # could mean "no augmentation" and is refused)
    model, train = config_from_dict({"model": None, "train": None})
    assert model == PredictorConfig() and train == TrainConfig()


def test_load_config_refuses_a_file_that_is_not_utf8(tmp_path):
    path = tmp_path / "train.yaml"
    path.write_bytes(b"\xff\xfe\n")
    with pytest.raises(ConfigError, match=f"{path}: error: not UTF-8 text"):
        load_config(path)


def test_numpy_numbers_are_taken_where_they_were_and_stored_as_python_floats():
    import numpy as np

    config = PredictorConfig(gamma=np.float32(0.25))
    assert config.gamma == 0.25 and type(config.gamma) is float  # the model header is JSON
    for up in (np.array([0, 1, 0]), [np.float32(0), np.int64(1), 0]):
        assert AugmentConfig(up=up).up == (0.0, 1.0, 0.0)
