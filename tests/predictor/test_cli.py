"""aog train, aog evaluate and aog reproduce end to end, on small synthetic data."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from aog.cli import main
from predictor.io import read_header

from ..conftest import CARD_TASK, SMALL_AOG
from ..conftest import run_cli as run

TINY_FLAGS = ["--hidden", "8", "--epochs", "2", "--seed", "1", "--quiet", "--min-history", "5"]



@pytest.fixture(scope="module")
def card_demos(tmp_path_factory):
    """Two dataset folders of synthetic card-making episodes (train: 3, test: 1 of another subject)."""
    import taskgraph as tg
    from envs.dataset import open_writer
    from envs.synthetic import synthesize_episodes

    graph = tg.load(CARD_TASK)
    root = tmp_path_factory.mktemp("demos")
    for name, subject, count in (("train", "steady", 3), ("test", "brisk", 1)):
        with open_writer(root / name, graph) as writer:
            for ep in synthesize_episodes(graph, subject=subject, episodes=count, seed=0):
                writer.append(ep)
    return root


@pytest.fixture(scope="module")
def trained(card_demos, tmp_path_factory):
    out = tmp_path_factory.mktemp("model") / "card.pt"
    code = main(["train", str(CARD_TASK), "--demos", str(card_demos / "train"), "--out", str(out), *TINY_FLAGS])
    assert code == 0
    return out


def test_train_writes_the_model_the_curve_and_the_config(trained, card_demos):
    import yaml

    from predictor.io import read_header

    assert trained.is_file()
    assert trained.with_name("card.curve.png").read_bytes()[:4] == b"\x89PNG"
    config = yaml.safe_load(trained.with_name("card.config.yaml").read_text())
    assert config["model"]["hidden"] == 8 and config["train"]["epochs"] == 2 and config["train"]["seed"] == 1
    header = read_header(trained)
    assert header["task"] == "card_making" and header["training"]["epochs"] == 2
    assert len(header["training"]["history"]) == 2
    # the decoder's dwell times, as aog demo stores them: mean frames per action segment of the demos
    import taskgraph as tg
    from envs.dataset import load_dataset
    from predictor.online import action_frames

    graph = tg.load(CARD_TASK)
    expected = action_frames(load_dataset(card_demos / "train").episodes, graph)
    np.testing.assert_allclose(header["action_frames"], expected, rtol=1e-12)
    assert len(header["action_frames"]) == len(graph.actions)


def test_train_flags_override_the_config_file(tmp_path, card_demos, capsys):
    cfg = tmp_path / "train.yaml"
    cfg.write_text("model:\n  hidden: 4\n  mode: intention\ntrain:\n  epochs: 1\n")
    out = tmp_path / "m.pt"
    code, stdout, err = run(capsys, "train", CARD_TASK, "--demos", card_demos / "train", "--out", out,
                            "--config", cfg, "--hidden", "6", "--quiet")
    assert code == 0, err
    from predictor.io import read_header

    model = read_header(out)["config"]["model"]
    assert model["hidden"] == 6 and model["mode"] == "intention"
    assert "validation intention accuracy" in stdout and "validation MSE" not in stdout


def test_evaluate_prints_and_writes_json_and_plots(trained, card_demos, tmp_path, capsys):
    out_json = tmp_path / "eval.json"
    code, out, err = run(capsys, "evaluate", trained, "--demos", card_demos / "test", "--json", out_json,
                         "--plots", tmp_path)
    assert code == 0, err
    assert "intention accuracy:" in out and "per-action accuracy:" in out
    assert "trajectory MSE over the next 10 frames (0.5 s at 20 Hz):" in out  # what the frames mean in time
    result = json.loads(out_json.read_text())
    assert (result["fps"], result["horizon_frames"], result["horizon_s"]) == (20.0, 10, 0.5)
    assert 0.0 <= result["accuracy"] <= 1.0 and result["mse_cm2"] > 0
    assert set(result["per_action"]) == set(result["actions"]) and len(result["confusion"]) == 12
    for plot in result["plots"]:
        with open(plot, "rb") as fh:
            assert fh.read(4) == b"\x89PNG"


def test_evaluate_refuses_a_dataset_of_another_task(trained, tmp_path, capsys):
    import taskgraph as tg
    from envs.dataset import open_writer

    from .conftest import make_episode

    graph = tg.parse(SMALL_AOG, "small.aog")
    with open_writer(tmp_path / "small", graph) as writer:
        writer.append(make_episode([0] * 40))
    code, out, err = run(capsys, "evaluate", trained, "--demos", tmp_path / "small")
    assert code == 2 and "Traceback" not in err
    assert "graph" in err and out == ""


def test_data_at_another_frame_rate_than_the_model_is_refused(trained, card_demos, tmp_path, capsys):
    import taskgraph as tg
    from envs.dataset import load_dataset, open_writer

    assert read_header(trained)["fps"] == 20.0  # the rate of the demos it trained on
    graph = tg.load(CARD_TASK)
    with open_writer(tmp_path / "fast", graph, fps=30.0) as writer:
        for ep in load_dataset(card_demos / "test").episodes:
            writer.append(ep)
    message = "fast: error: recorded at 30 Hz, but " + str(trained) + " was trained on 20 Hz data"
    code, out, err = run(capsys, "evaluate", trained, "--demos", tmp_path / "fast")
    assert code == 2 and message in err and out == ""
    code, out, err = run(capsys, "progress", CARD_TASK, "--model", trained, "--episodes", tmp_path / "fast")
    assert code == 2 and message in err
    code, out, err = run(capsys, "train", CARD_TASK, "--demos", card_demos / "train", "--valid", tmp_path / "fast",
                         "--out", tmp_path / "m.pt", *TINY_FLAGS)
    assert code == 2 and "fast: error: recorded at 30 Hz, and --demos" in err and not (tmp_path / "m.pt").exists()


def test_evaluate_refuses_a_truncated_model_with_exit_2(trained, card_demos, tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    data = trained.read_bytes()
    bad.write_bytes(data[: len(data) // 3])
    code, _, err = run(capsys, "evaluate", bad, "--demos", card_demos / "test")
    assert code == 2 and "may be truncated or corrupted" in err and "Traceback" not in err


def test_train_with_a_bad_config_exits_2(tmp_path, card_demos, capsys):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("score: additive\n")
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", card_demos / "train", "--out", tmp_path / "m.pt",
                       "--config", cfg)
    assert code == 2 and "score must be one of dot, general, cosine" in err


def _kinect_file(path, *, test: bool, clips_per_action=(3, 1, 1)):
    """A small file in the public dataset's format: joblib dict of splits, trajectories in cm."""
    import joblib

    import taskgraph as tg
    from envs.synthetic import load_layout, rest_position, synthesize_action

    graph = tg.load(CARD_TASK)
    layout = load_layout(None, graph)
    rng = np.random.default_rng(0)
    data = {}
    for split, count in zip(("train", "valid", "test"), clips_per_action):
        if split == "test" and not test:
            continue
        subject = "brisk" if split == "test" else "steady"
        part = {"traj": [], "speed": [], "feature": [], "action": [], "id": []}
        for action in graph.actions:
            for k in range(count):
                traj = synthesize_action(graph, layout, subject, action, rest_position(layout, subject), rng) * 100
                part["traj"].append(traj.astype(np.float32))
                part["speed"].append(np.diff(traj, axis=0, prepend=traj[:1]))
                part["feature"].append(traj.astype(np.float32))
                part["action"].append(graph.labels[action])
                part["id"].append(f"{graph.labels[action]}_{k}")
        data[split] = part
    joblib.dump(data, path)
    return path


@pytest.mark.slow
@pytest.mark.parametrize("with_test", [True, False])
def test_reproduce_end_to_end_on_a_small_kinect_file(tmp_path, capsys, with_test):
    data = _kinect_file(tmp_path / "kinect.pkl", test=with_test)
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text("model:\n  hidden: 8\n  classifier_hidden: 8\ntrain:\n  epochs: 1\n")
    out_json = tmp_path / "table1.json"
    seeds = 2 if with_test else 1
    code, out, err = run(capsys, "reproduce", "--data", data, "--config", cfg, "--json", out_json, "--seeds", seeds,
                         "--quiet")
    assert code == 0, err
    result = json.loads(out_json.read_text())
    assert result["evaluated_on"] == ("test" if with_test else "valid")
    table = result["table1"]
    assert set(table) == {"single_intention", "single_trajectory", "multi"}
    assert set(table["single_intention"]) == {"accuracy"} and set(table["single_trajectory"]) == {"mse_cm2"}
    assert set(table["multi"]) == {"accuracy", "mse_cm2"}
    assert 0 <= table["multi"]["accuracy"] <= 1 and table["multi"]["mse_cm2"] > 0
    assert result["seconds"] > 0 and len(result["runs"]) == 3 * seeds and result["seeds"] == seeds
    raw = data.read_bytes()
    assert result["data"] == {"file": str(data), "bytes": len(raw), "sha256": hashlib.sha256(raw).hexdigest()}
    assert set(result["software"]) >= {"aog-hrc", "torch"}
    assert set(result["table1_full_history"]["multi"]) == {"accuracy", "mse_cm2"}
    if seeds > 1:
        assert "+-" in out and result["spread"]["multi"]["accuracy"] >= 0
    assert "0.899" in out and "5.909" in out and "0.930" in out and "5.508" in out  # the paper's numbers beside
    assert ("(actor B, a new person)" in out) == with_test
    if not with_test:
        assert "no test split" in out
    table2 = result["table2"]
    assert set(table2) == {"none", "k1", "k2", "k5"}
    for key in table2:
        assert set(table2[key]) >= {"accuracy", "mse_cm2", "ms_per_sample", "method", "block"}
    assert table2["k5"]["method"] == "nrls" and table2["k5"]["block"] == "neuron"
    assert "5-step NRLS-PAA" in out and "3.964" in out  # Table 2 beside the paper's numbers


def test_reproduce_on_a_missing_file_exits_2(tmp_path, capsys):
    code, _, err = run(capsys, "reproduce", "--data", tmp_path / "nope.pkl")
    assert code == 2 and "no such file" in err


def test_reproduce_refuses_before_training_what_would_fail_after(tmp_path, capsys, monkeypatch):
    import joblib

    import predictor.train

    def fail(*args, **kwargs):
        pytest.fail("reproduce trained a model before refusing")

    monkeypatch.setattr(predictor.train, "train_model", fail)
    data = _kinect_file(tmp_path / "k.pkl", test=True, clips_per_action=(1, 1, 1))
    before = data.read_bytes()
    code, _, err = run(capsys, "reproduce", "--data", data, "--json", data)  # the dataset is an input
    assert code == 2 and f"{data}: error: is an input of this command" in err and data.read_bytes() == before
    (tmp_path / "h3.yaml").write_text("horizon: 3\n")
    code, _, err = run(capsys, "reproduce", "--data", data, "--config", tmp_path / "h3.yaml")
    assert code == 2 and "Table 2 adapts with k = 1, 2, 5 steps, which needs a horizon of at least 5" in err
    splits = joblib.load(data)
    for name, clips in (("empty", 0), ("short", 25)):  # no clips; clips of 25 frames, under 20 + 10 of full history
        part = {key: [value[:clips] for value in values] if key == "traj" else list(values)
                for key, values in splits["test"].items()}
        if clips == 0:
            part = {key: [] for key in part}
        joblib.dump({**splits, "test": part}, tmp_path / f"{name}.pkl")
        code, _, err = run(capsys, "reproduce", "--data", tmp_path / f"{name}.pkl", "--no-table2")
        message = ("the 'test' split holds no clips" if clips == 0 else
                   "the 'test' split gives no windows for the full-history table: a clip needs at least 30 frames")
        assert code == 2 and err.startswith(f"{tmp_path / name}.pkl: error: {message}"), err


def test_evaluate_adapt_rows_and_refusals(tmp_path, capsys):
    import taskgraph as tg
    from envs.dataset import open_writer
    from envs.synthetic import synthesize_episodes
    from predictor.config import PredictorConfig
    from predictor.io import model_header, save_model
    from predictor.model import MultiTaskPredictor

    graph = tg.load(CARD_TASK)
    model = MultiTaskPredictor(PredictorConfig(hidden=8, classifier_hidden=8), len(graph.actions)).eval()
    save_model(tmp_path / "m.pt", model, model_header(graph, model))
    ep = synthesize_episodes(graph, subject="lefty", episodes=1, seed=0)[0]
    from envs.episode import Episode

    with open_writer(tmp_path / "demos", graph) as writer:
        writer.append(Episode(ep.positions[:80], ep.labels[:80], ep.valid[:80], ep.timestamps[:80], kind="task"))
    out_json = tmp_path / "adapt.json"
    code, out, err = run(capsys, "evaluate", tmp_path / "m.pt", "--demos", tmp_path / "demos", "--adapt", "rls,sgd",
                         "--steps", "1,2", "--json", out_json, "--quiet")
    assert code == 0, err
    rows = json.loads(out_json.read_text())["rows"]
    assert [(r["method"], r["k"]) for r in rows] == [("none", None), ("rls", 1), ("rls", 2), ("sgd", 1), ("sgd", 2)]
    assert all("mse_change" in r for r in rows[1:]) and "vs none" in out
    assert (tmp_path / "m-demos.adapt.png").stat().st_size > 1000
    code, _, err = run(capsys, "evaluate", tmp_path / "m.pt", "--demos", tmp_path / "demos", "--adapt", "magic")
    assert code == 2 and "--adapt takes a comma list of" in err
    for bad in ("0", "-1", "many", "inf"):
        with pytest.raises(SystemExit) as stop:  # argparse's own refusal: usage and the reason, exit 2
            run(capsys, "evaluate", tmp_path / "m.pt", "--demos", tmp_path / "demos", "--adapt", "nrls",
                "--variance-bound", bad)
        assert stop.value.code == 2
        assert f"--variance-bound: takes a finite number > 0 or 'none'; got '{bad}'" in capsys.readouterr().err
    for extra in (("--block", "dense"), ("--variance-bound", "5"), ("--block", "gate", "--variance-bound", "none")):
        code, _, err = run(capsys, "evaluate", tmp_path / "m.pt", "--demos", tmp_path / "demos", "--adapt", "rls,sgd",
                           *extra)
        assert code == 2 and f"appl{'ies' if len(extra) == 2 else 'y'} to nrls only; got --adapt rls,sgd" in err
    for bound in ("none", "1"):  # given, even as the default's value
        code, _, err = run(capsys, "evaluate", tmp_path / "m.pt", "--demos", tmp_path / "demos", "--steps", "1,2",
                           "--variance-bound", bound, "--json", out_json, "--quiet")
        assert code == 0 and "--steps, --variance-bound apply only with --adapt; ignored" in err
    code, _, err = run(capsys, "evaluate", tmp_path / "m.pt", "--demos", tmp_path / "demos", "--adapt", "rls",
                       "--variance-bound", "1")
    assert code == 2 and "--variance-bound applies to nrls only; got --adapt rls" in err
    for bad in ("0", "1,-2", "five", ","):  # refused with or without --adapt
        for extra in ((), ("--adapt", "nrls")):
            with pytest.raises(SystemExit) as stop:
                run(capsys, "evaluate", tmp_path / "m.pt", "--demos", tmp_path / "demos", *extra, "--steps", bad)
            assert stop.value.code == 2
            assert f"--steps: takes a comma list of integers >= 1, e.g. 1,2,5; got '{bad}'" in capsys.readouterr().err


def test_evaluate_adapt_rows_start_from_a_persons_adapted_weights(tmp_path, capsys):
    import torch

    import taskgraph as tg
    from envs.dataset import open_writer
    from envs.episode import Episode
    from envs.synthetic import synthesize_episodes
    from predictor.adapt import make_adaptor
    from predictor.config import PredictorConfig
    from predictor.io import model_header, read_header, save_adaptation, save_model
    from predictor.model import MultiTaskPredictor

    graph = tg.load(CARD_TASK)
    torch.manual_seed(0)
    model = MultiTaskPredictor(PredictorConfig(hidden=8, classifier_hidden=8), len(graph.actions)).eval()
    save_model(tmp_path / "m.pt", model, model_header(graph, model))
    ep = synthesize_episodes(graph, subject="lefty", episodes=1, seed=0)[0]
    with open_writer(tmp_path / "demos", graph) as writer:
        writer.append(Episode(ep.positions[:80], ep.labels[:80], ep.valid[:80], ep.timestamps[:80], kind="task"))
    person = make_adaptor("sgd", model)
    with torch.no_grad():
        person.model.encoder.weight_hh.mul_(0.5)  # weights unlike the trained ones
    save_adaptation(tmp_path / "p.pt", person, read_header(tmp_path / "m.pt"))
    out_json = tmp_path / "adapt.json"
    code, out, err = run(capsys, "evaluate", tmp_path / "m.pt", "--demos", tmp_path / "demos", "--adapt", "sgd",
                         "--steps", "1", "--adapted", tmp_path / "p.pt", "--json", out_json, "--quiet")
    assert code == 0, err
    rows = json.loads(out_json.read_text())["rows"]
    assert [(r["method"], r["k"], r["start"]) for r in rows] == [("none", None, False), ("none", None, True),
                                                                ("sgd", 1, True)]
    assert rows[1]["mse_change"] is not None and abs(rows[1]["mse_cm2"] - rows[0]["mse_cm2"]) > 1e-6
    assert f"* starts from the adapted weights in {tmp_path / 'p.pt'}" in out and "\nnone*" in out
    code, _, err = run(capsys, "evaluate", tmp_path / "m.pt", "--demos", tmp_path / "demos", "--adapted",
                       tmp_path / "p.pt", "--json", out_json, "--quiet")
    assert code == 0 and "--adapted applies only with --adapt; ignored" in err
    code, _, err = run(capsys, "evaluate", tmp_path / "m.pt", "--demos", tmp_path / "demos", "--adapt", "none",
                       "--adapted", tmp_path / "m.pt")
    assert code == 2 and "it is a predictor model (give it to --model)" in err
    saved = (tmp_path / "p.pt").read_bytes()
    code, _, err = run(capsys, "evaluate", tmp_path / "m.pt", "--demos", tmp_path / "demos", "--adapt", "none",
                       "--adapted", tmp_path / "p.pt", "--json", tmp_path / "p.pt")
    assert code == 2 and "is an input of this command" in err and (tmp_path / "p.pt").read_bytes() == saved


@pytest.mark.slow
def test_train_chain_trains_on_whole_task_episodes_chained_from_clips(tmp_path, card_demos, capsys):
    data = _kinect_file(tmp_path / "kinect.pkl", test=False)
    for split in ("train", "valid"):
        code, _, err = run(capsys, "record", CARD_TASK, "--from-kinect", data, "--split", split, "--out",
                           tmp_path / split, "-q")
        assert code == 0, err
    out = tmp_path / "chained.pt"
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", tmp_path / "train", "--valid", tmp_path / "valid",
                       "--chain", 4, "--out", out, *[f for f in TINY_FLAGS if f != "--quiet"])
    assert code == 0, err
    assert "on 4 episodes from" in err and "(4 chained from its clips)" in err
    training = read_header(out)["training"]
    assert training["chained_episodes"] == 4 and training["train_episodes"] == 4 and training["valid_episodes"] == 1
    # a dataset without clips has nothing to chain
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", card_demos / "train", "--chain", 4, "--out",
                       tmp_path / "x.pt", *TINY_FLAGS)
    assert code == 2 and "--chain needs action clips to chain" in err and not (tmp_path / "x.pt").exists()
    # clips missing for one action: the folder is named (it said "clips: error:")
    import taskgraph as tg
    from envs.dataset import load_dataset, open_writer

    graph = tg.load(CARD_TASK)
    with open_writer(tmp_path / "few", graph) as writer:
        for ep in load_dataset(tmp_path / "train").episodes:
            if graph.resolve(int(ep.labels[0])) != "glue_baymax":
                writer.append(ep)
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", tmp_path / "few", "--chain", 4, "--out",
                       tmp_path / "y.pt", *TINY_FLAGS)
    assert code == 2 and f"{tmp_path / 'few'}: error:" in err and "glue_baymax" in err


def test_table2_says_which_model_it_streams_when_there_are_several_seeds():
    from predictor.reproduce import PAPER_TABLE2, format_table2

    rows = {key: {**row, "ms_per_sample": 1.0} for key, row in PAPER_TABLE2.items()}
    assert format_table2(rows).startswith("Table 2")
    assert format_table2(rows, seeds=3).splitlines()[0] == "(the multi-task model of seed 0 of 3, streamed once)"


def test_reproduce_names_the_file_and_split_that_give_no_windows(tmp_path, capsys):
    import joblib

    rng = np.random.default_rng(0)

    def split(frames):
        trajs = [np.cumsum(rng.normal(0, 1, (frames, 3)), axis=0) + [0, 0, 80] for _ in range(12)]
        return {"traj": trajs, "action": list(range(12))}

    data = tmp_path / "short.pkl"
    joblib.dump({"train": split(2), "valid": split(40)}, data)
    code, _, err = run(capsys, "reproduce", "--data", data, "--epochs", 1, "--quiet")
    assert code == 2 and err.startswith(f"{data} (split 'train'): error: the training episodes give no windows"), err
