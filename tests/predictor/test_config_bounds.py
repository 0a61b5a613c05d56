"""Config bounds and overrides: inclusive limits, factors that could reach 0, flat keys, numbers past the float
range (each test fails under a mutant that survived before, or on the code before it was fixed)."""
import pytest

from predictor.config import AugmentConfig, PredictorConfig, TrainConfig, config_from_dict, config_to_dict
from predictor.errors import ConfigError


def test_the_inclusive_bounds_are_accepted():
    assert PredictorConfig(n_history=10, min_history=10).min_history == 10  # no padding at all
    assert AugmentConfig(arc_mirror=1.0).arc_mirror == 1.0                  # every arc mirrored
    assert TrainConfig(patience=0).patience == 0                            # early stopping off


@pytest.mark.parametrize("kw", [{"scale": 1.0}, {"time_warp": 1.0}, {"arc_scale": 1.0}, {"arc_scale": 1.5}])
def test_factors_that_could_reach_zero_are_refused(kw):
    with pytest.raises(ConfigError, match="must be < 1"):
        AugmentConfig(**kw)


@pytest.mark.parametrize("values", [{"min_history": 0}, {"model": {"min_history": -3}}])
def test_min_history_must_be_a_positive_integer(values):
    with pytest.raises(ConfigError, match="min_history must be an integer >= 1"):
        config_from_dict(values)


def test_a_flat_key_overrides_the_section():
    model, train = config_from_dict({"model": {"hidden": 8}, "hidden": 16, "train": {"lr": 0.1}, "lr": 0.2})
    assert model.hidden == 16 and train.lr == 0.2


def test_config_to_dict_keeps_a_train_config():
    assert "train" in config_to_dict(PredictorConfig(), TrainConfig())


@pytest.mark.parametrize("text", ["lr: 1" + "0" * 400, "model: {gamma: 1" + "0" * 400 + "}"])
def test_an_integer_too_large_for_a_float_is_a_config_error(text):  # was an OverflowError
    from predictor.config import load_yaml
    with pytest.raises(ConfigError):
        config_from_dict(load_yaml(text))
