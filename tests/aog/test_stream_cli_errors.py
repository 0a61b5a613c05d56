"""aog progress and aog evaluate: sources, empty datasets, bad options and outputs refused up front, clean JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ..conftest import CARD_TASK, refused
from ..conftest import run_cli as run


def strict_json(text: str):
    """json.loads that refuses NaN and Infinity (which Python's json accepts, but JSON does not)."""
    def bare(name):
        raise AssertionError(f"bare {name} in the JSON")

    return json.loads(text, parse_constant=bare)


def _dataset(path, episodes):
    import taskgraph as tg
    from envs.dataset import open_writer

    with open_writer(path, tg.load(CARD_TASK)) as writer:
        for ep in episodes:
            writer.append(ep)
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A tiny model of the card task, and datasets: one 80-frame task episode, none, label 99, 15 frames."""
    import taskgraph as tg
    from envs.episode import Episode
    from envs.synthetic import synthesize_episodes
    from predictor.config import PredictorConfig
    from predictor.io import model_header, save_model
    from predictor.model import MultiTaskPredictor

    graph = tg.load(CARD_TASK)
    root = tmp_path_factory.mktemp("stream")
    model = MultiTaskPredictor(PredictorConfig(hidden=8, classifier_hidden=8), len(graph.actions)).eval()
    save_model(root / "m.pt", model, model_header(graph, model))
    ep = synthesize_episodes(graph, subject="lefty", episodes=1, seed=0)[0]

    def cut(frames, labels=None):
        return Episode(ep.positions[:frames], ep.labels[:frames] if labels is None else labels, ep.valid[:frames],
                       ep.timestamps[:frames], kind="task", source="synthetic:lefty")

    return {
        "model": root / "m.pt",
        "demos": _dataset(root / "demos", [cut(80)]),
        "empty": _dataset(root / "empty", []),
        "bad": _dataset(root / "bad", [cut(80, np.full(80, 99, dtype=np.int64))]),
        "short": _dataset(root / "short", [cut(15)]),
    }


def progress(files, *extra):
    return ["progress", CARD_TASK, "--model", files["model"], *extra]


def no_stream(monkeypatch):
    """Make any streaming fail the test: a refusal must come before the work."""
    import predictor.adapt.stream
    import predictor.evaluate
    import predictor.online

    def fail(*args, **kwargs):
        pytest.fail("the command started its work before refusing")

    monkeypatch.setattr(predictor.online.OnlinePipeline, "run_episode", fail)
    monkeypatch.setattr(predictor.adapt.stream, "run_stream", fail)
    monkeypatch.setattr(predictor.evaluate, "evaluate_model", fail)


# 1: --synthetic is a subject only, --episodes a dataset folder only
def test_progress_synthetic_never_reads_a_folder_of_that_name(files, tmp_path, monkeypatch, capsys):
    import shutil

    shutil.copytree(files["demos"], tmp_path / "lefty")  # an 80-frame dataset named like the subject
    monkeypatch.chdir(tmp_path)
    code, _, err = run(capsys, *progress(files, "--synthetic", "lefty", "--chain", "1", "--adapt", "none",
                                         "--json", "p.json"))
    assert code == 0, err
    result = strict_json((tmp_path / "p.json").read_text())
    assert result["source"] == "lefty" and result["episodes"] == 1 and result["frames"] > 200  # synthesised


def test_progress_episodes_never_synthesises_a_subject(files, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(capsys, *progress(files, "--episodes", "steady"))
    assert code == 2 and err.strip() == "steady: error: no such folder (record a dataset there with 'aog record')"


def test_progress_refuses_an_unknown_subject(files, capsys):
    code, _, err = run(capsys, *progress(files, "--synthetic", "nobody"))
    assert code == 2 and err.startswith("aog progress: error: --synthetic: unknown subject 'nobody'; choose one of")


# 2: an empty dataset is refused, naming the folder
def test_progress_refuses_an_empty_dataset(files, capsys):
    code, _, err = run(capsys, *progress(files, "--episodes", files["empty"], "--adapt", "none"))
    assert code == 2 and err.startswith(f"{files['empty']}: error: no episodes") and "internal error" not in err


@pytest.mark.parametrize("extra", [(), ("--adapt", "nrls")])
def test_evaluate_refuses_an_empty_dataset(files, tmp_path, capsys, extra):
    out_json = tmp_path / "out.json"
    code, out, err = run(capsys, "evaluate", files["model"], "--demos", files["empty"], *extra, "--json", out_json,
                         "--plots", tmp_path)
    assert code == 2 and err.startswith(f"{files['empty']}: error: no episodes to evaluate on")
    assert out == "" and not out_json.exists() and list(tmp_path.iterdir()) == []


# 3, 4: --json - is stdout with --adapt too, and the JSON has no bare NaN
def test_evaluate_adapt_json_dash_is_stdout(files, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, "evaluate", files["model"], "--demos", files["demos"], "--adapt", "rls", "--json",
                         "-", "--plots", tmp_path)
    assert code == 0, err
    rows = strict_json(out)["rows"]  # stdout holds the JSON and nothing else
    assert [r["method"] for r in rows] == ["none", "rls"]
    assert not (tmp_path / "-").exists() and "wrote" in err
    # stderr is not a terminal: no progress bar, a line per streamed setting instead
    assert "aog evaluate: 1/2 streamed: no adaptation (" in err and "aog evaluate: 2/2 streamed: rls k=5 (" in err


def test_progress_json_dash_is_stdout(files, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, *progress(files, "--episodes", files["demos"], "--adapt", "none", "--json", "-"))
    assert code == 0, err
    result = strict_json(out)  # stdout holds the JSON and nothing else
    assert set(result["intention_accuracy"]) == {"raw", "masked", "filtered"}
    assert not (tmp_path / "-").exists() and "1 episode, 80 frames" in err and "wrote progress_timeline.png" in err


def test_progress_refuses_live_with_json_on_stdout(files, capsys, monkeypatch):
    no_stream(monkeypatch)
    code, _, err = run(capsys, *progress(files, "--synthetic", "steady", "--live", "--json", "-"))
    assert code == 2 and "--live draws on stdout, where --json - would write the JSON" in err


def test_json_writes_undefined_figures_as_null():
    from predictor.evaluate import to_json

    text = to_json({"a": float("nan"), "b": [np.float64(np.inf), 1.5], "c": np.arange(2), "d": (np.float32(2),)})
    assert strict_json(text) == {"a": None, "b": [None, 1.5], "c": [0, 1], "d": [2.0]}


def test_rows_print_undefined_figures_as_a_dash():
    from aog.commands.evaluate import format_rows

    row = {"method": "sgd", "k": 2, "block": None, "accuracy": None, "mse_cm2": None, "mse_change": None,
           "skipped": 0, "ms_per_sample": None}
    last = format_rows([row]).splitlines()[-1]
    assert last.split() == ["sgd", "2", "-", "-", "-", "-", "0", "-"]


# 5: --params applies to nrls, sgd and adam only
def test_progress_refuses_params_with_rls(files, capsys, monkeypatch):
    no_stream(monkeypatch)
    code, _, err = run(capsys, *progress(files, "--synthetic", "lefty", "--adapt", "rls", "--params",
                                         "encoder.weight_hh"))
    assert code == 2
    assert err.strip() == ("aog progress: error: --params applies to nrls, sgd and adam (rls adapts the last "
                           "linear layer); got --adapt rls")


@pytest.mark.parametrize("methods, message", [
    ("rls", "--params applies to nrls, sgd and adam (rls adapts the last linear layer); got --adapt rls"),
    ("rls,nrls", "--params: parameter pattern 'nomatch' matches none of the model's parameters"),
])
def test_evaluate_refuses_params_it_would_ignore_or_not_find(files, capsys, monkeypatch, methods, message):
    no_stream(monkeypatch)
    code, _, err = run(capsys, "evaluate", files["model"], "--demos", files["demos"], "--adapt", methods,
                       "--params", "nomatch")
    assert code == 2 and err.startswith(f"aog evaluate: error: {message}")


# 6: every output path is checked before any work
def test_progress_refuses_a_json_folder_before_streaming(files, tmp_path, capsys, monkeypatch):
    no_stream(monkeypatch)
    (tmp_path / "out").mkdir()
    code, _, err = run(capsys, *progress(files, "--episodes", files["demos"], "--json", tmp_path / "out"))
    assert code == 2 and err.strip() == f"{tmp_path / 'out'}: error: is a folder; give a file name"
    assert list(tmp_path.iterdir()) == [tmp_path / "out"]  # no timeline plot either


def test_progress_refuses_a_plot_under_a_file_before_streaming(files, tmp_path, capsys, monkeypatch):
    no_stream(monkeypatch)
    (tmp_path / "f").write_text("a file")
    code, _, err = run(capsys, *progress(files, "--episodes", files["demos"], "--plot", tmp_path / "f" / "t.png"))
    assert code == 2 and err.strip() == f"{tmp_path / 'f' / 't.png'}: error: cannot be created: {tmp_path / 'f'} is a file"


@pytest.mark.parametrize("extra", [(), ("--adapt", "rls")])
@pytest.mark.parametrize("option", ["--json", "--plots"])
def test_evaluate_refuses_outputs_under_a_file_before_evaluating(files, tmp_path, capsys, monkeypatch, option, extra):
    no_stream(monkeypatch)
    model = tmp_path / "card.pt"
    model.write_bytes(files["model"].read_bytes())
    target = model / "x.json" if option == "--json" else model
    code, _, err = run(capsys, "evaluate", model, "--demos", files["demos"], option, target, *extra)
    assert code == 2 and f": error: cannot be created: {model} is a file" in err and err.startswith(str(model))
    assert "File exists" not in err


# 7: errors name the dataset, the episode file or the option
@pytest.mark.parametrize("extra", [(), ("--adapt", "rls")])
def test_evaluate_names_the_episode_file_of_an_unknown_label(files, capsys, extra):
    code, _, err = run(capsys, "evaluate", files["model"], "--demos", files["bad"], *extra)
    assert code == 2
    assert err.startswith(f"{files['bad'] / 'episodes' / '000000.npz'}: error: label(s) [99] are not actions of "
                          "task 'card_making'")


def test_progress_names_the_episode_file_of_an_unknown_label(files, capsys):
    code, _, err = run(capsys, *progress(files, "--episodes", files["bad"], "--adapt", "none"))
    assert code == 2
    assert err.startswith(f"{files['bad'] / 'episodes' / '000000.npz'}: error: label(s) [99] are not actions")


@pytest.mark.parametrize("extra", [(), ("--adapt", "rls")])
def test_evaluate_names_the_dataset_that_gives_no_windows(files, tmp_path, capsys, extra):
    code, _, err = run(capsys, "evaluate", files["model"], "--demos", files["short"], *extra, "--plots", tmp_path)
    assert code == 2 and err.startswith(f"{files['short']}: error: the episodes give no windows: each needs at least "
                                        "20 frames")


def test_evaluate_names_steps_beyond_the_horizon(files, capsys, monkeypatch):
    no_stream(monkeypatch)
    code, _, err = run(capsys, "evaluate", files["model"], "--demos", files["demos"], "--adapt", "nrls",
                       "--steps", "1,11")
    assert code == 2 and err.strip() == "aog evaluate: error: --steps takes integers in 1..10 (the model's horizon); got 1,11"


# 8: --live into a pipe: each episode's last frame once, on its own lines, and no waiting unless asked
def test_progress_live_into_a_pipe_prints_clean_lines_without_waiting(files, tmp_path, capsys, monkeypatch):
    import time

    sleeps = []
    monkeypatch.setattr(time, "sleep", sleeps.append)
    args = progress(files, "--episodes", files["demos"], "--adapt", "none", "--live", "--plot", tmp_path / "t.png")
    code, out, err = run(capsys, *args)
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0].startswith("episode       1/1  frame 80/80")  # only the last frame, once
    assert out.count("frame ") == 1
    assert any(line.startswith("1 episode, 80 frames at 20 Hz (") for line in lines)  # the report on its own line
    assert sleeps == []  # stdout is not a terminal: no frame rate unless --speed is given
    code, _, err = run(capsys, *args, "--speed", "2")
    assert code == 0, err
    assert len(sleeps) == 80  # a frame rate (its timing: test_live_playback_runs_at_the_model_rate_...)


# 9: option checks
def test_evaluate_refuses_an_empty_adapt_list(files, capsys, monkeypatch):
    no_stream(monkeypatch)
    code, out, err = run(capsys, "evaluate", files["model"], "--demos", files["demos"], "--adapt", "")
    assert code == 2 and err.startswith("aog evaluate: error: --adapt takes a comma list of") and out == ""


@pytest.mark.parametrize("speed", ["-1", "nan", "fast"])
def test_progress_refuses_a_negative_speed(files, capsys, speed):
    err = refused(capsys, *progress(files, "--synthetic", "lefty", "--speed", speed))
    assert f"--speed: expected a number >= 0 (0 = as fast as possible); got '{speed}'" in err


def test_progress_checks_steps_only_when_adapting(files, tmp_path, capsys, monkeypatch):
    code, _, err = run(capsys, *progress(files, "--episodes", files["demos"], "--adapt", "none", "--steps", "11",
                                         "--plot", tmp_path / "t.png"))
    assert code == 0, err  # k is unused without adaptation, as in aog evaluate without --adapt
    no_stream(monkeypatch)
    code, _, err = run(capsys, *progress(files, "--episodes", files["demos"], "--adapt", "nrls", "--steps", "11"))
    assert code == 2 and err.strip() == "aog progress: error: --steps takes integers in 1..10 (the model's horizon); got 11"
    assert "expected a positive integer; got 0" in refused(capsys, *progress(files, "--synthetic", "lefty",
                                                                             "--steps", "0"))


def test_evaluate_warns_of_adapt_options_without_adapt(files, tmp_path, capsys):
    code, out, err = run(capsys, "evaluate", files["model"], "--demos", files["demos"], "--intention", "trained",
                         "--plots", tmp_path)
    assert code == 0 and "intention accuracy:" in out
    assert "aog evaluate: warning: --intention applies only with --adapt; ignored" in err


@pytest.mark.parametrize("extra", [(), ("--adapt", "rls")])
def test_evaluate_refuses_min_history_beyond_the_model_with_or_without_adapt(files, capsys, monkeypatch, extra):
    no_stream(monkeypatch)
    code, _, err = run(capsys, "evaluate", files["model"], "--demos", files["demos"], "--min-history", "500", *extra)
    assert code == 2
    assert err.strip() == "aog evaluate: error: --min-history must be in 1..20 (the model's history length); got 500"


def test_evaluate_adapt_uses_min_history(files, tmp_path, capsys):
    def samples(*extra):
        code, out, err = run(capsys, "evaluate", files["model"], "--demos", files["demos"], "--adapt", "none",
                             "--json", "-", "--plots", tmp_path, *extra)
        assert code == 0, err
        return strict_json(out)["rows"][0]["samples"]

    assert samples("--min-history", "20") == samples() - 10  # 80 frames: windows end at 19..69, not 9..69


# 10: a folder as the model, a missing dataset folder
@pytest.mark.parametrize("command", ["evaluate", "progress"])
def test_a_folder_given_as_the_model_is_named_a_folder(files, tmp_path, capsys, command):
    if command == "evaluate":
        argv = ["evaluate", tmp_path, "--demos", files["demos"], "--plots", tmp_path]
    else:
        argv = ["progress", CARD_TASK, "--model", tmp_path, "--episodes", files["demos"], "--plot", tmp_path / "t.png"]
    code, _, err = run(capsys, *argv)
    assert code == 2 and err.strip() == f"{tmp_path}: error: is a folder, not a model file (give the file 'aog train' wrote)"


@pytest.mark.parametrize("extra", [(), ("--adapt", "rls")])
def test_evaluate_says_a_missing_dataset_folder_does_not_exist(files, tmp_path, capsys, extra):
    code, _, err = run(capsys, "evaluate", files["model"], "--demos", tmp_path / "nope", *extra)
    assert code == 2 and err.strip() == f"{tmp_path / 'nope'}: error: no such folder (record a dataset there with 'aog record')"


# An output that is also an input is refused before any work: writing it would destroy the input
@pytest.mark.parametrize("command", ["evaluate", "progress"])
def test_an_output_that_is_an_input_is_refused_and_the_input_kept(files, tmp_path, capsys, monkeypatch, command):
    no_stream(monkeypatch)
    model = tmp_path / "card.pt"
    model.write_bytes(files["model"].read_bytes())
    before = model.read_bytes()
    argv = (["evaluate", model, "--demos", files["demos"]] if command == "evaluate"
            else ["progress", CARD_TASK, "--model", model, "--episodes", files["demos"]])
    for option, target in (("--json", model), ("--json", files["demos"] / "dataset.yaml")):
        manifest = (files["demos"] / "dataset.yaml").read_bytes()
        code, _, err = run(capsys, *argv, option, target)
        assert code == 2 and err.startswith(f"{target}: error: is an input of this command"), err
        assert model.read_bytes() == before and (files["demos"] / "dataset.yaml").read_bytes() == manifest


def test_progress_refuses_a_plot_format_it_cannot_write_before_streaming(files, tmp_path, capsys, monkeypatch):
    no_stream(monkeypatch)
    code, _, err = run(capsys, *progress(files, "--episodes", files["demos"], "--plot", tmp_path / "t.txt",
                                         "--json", tmp_path / "p.json"))
    assert code == 2 and "--plot: the timeline is written as .png, .svg, .pdf (or PNG without a suffix)" in err
    assert list(tmp_path.iterdir()) == []


def test_progress_names_the_seed_option(files, capsys):
    err = refused(capsys, *progress(files, "--synthetic", "lefty", "--seed", "-1"))
    assert "argument --seed: expected an integer >= 0; got '-1'" in err


def test_progress_warns_of_options_it_would_ignore(files, tmp_path, capsys):
    code, _, err = run(capsys, *progress(files, "--episodes", files["demos"], "--adapt", "sgd", "--block", "dense",
                                         "--speed", "3", "--off-graph", "--no-baseline",
                                         "--plot", tmp_path / "t.png"))
    assert code == 0, err
    assert "warning: --block applies only with --adapt nrls; ignored" in err
    assert "warning: --speed applies only with --live; ignored" in err
    assert "warning: --off-graph inserted nothing" in err  # the dataset's one task episode streams as recorded


@pytest.fixture(scope="module")
def single_task_models(files, tmp_path_factory):
    import taskgraph as tg
    from predictor.config import PredictorConfig
    from predictor.io import model_header, save_model
    from predictor.model import MultiTaskPredictor

    graph = tg.load(CARD_TASK)
    root = tmp_path_factory.mktemp("single")
    out = {}
    for mode in ("intention", "trajectory"):
        model = MultiTaskPredictor(PredictorConfig(hidden=8, classifier_hidden=8, mode=mode),
                                   len(graph.actions)).eval()
        save_model(root / f"{mode}.pt", model, model_header(graph, model))
        out[mode] = root / f"{mode}.pt"
    return out


def test_single_task_models_report_only_what_they_predict(files, single_task_models, tmp_path, capsys):
    rows = {}
    for mode, path in single_task_models.items():
        code, out, err = run(capsys, "evaluate", path, "--demos", files["demos"], "--adapt", "none", "--json", "-")
        assert code == 0, err
        rows[mode] = strict_json(out)["rows"][0]
    assert rows["intention"]["mse_cm2"] is None and rows["intention"]["accuracy"] is not None
    assert rows["trajectory"]["accuracy"] is None and rows["trajectory"]["mse_cm2"] > 0
    code, out, err = run(capsys, "progress", CARD_TASK, "--model", single_task_models["intention"], "--episodes",
                         files["demos"], "--adapt", "none", "--json", "-", "--plot", tmp_path / "t.png")
    assert code == 0 and strict_json(out)["mse_cm2"] is None and "trajectory MSE (10 frames ahead: 0.5 s): -" in err
    code, _, err = run(capsys, "progress", CARD_TASK, "--model", single_task_models["trajectory"], "--episodes",
                       files["demos"], "--adapt", "none")
    assert code == 2 and "a trajectory-only model (mode trajectory) has no intention classifier" in err


def test_evaluate_names_a_model_header_without_its_graph(files, tmp_path, capsys):
    import taskgraph as tg
    from predictor.io import load_model, save_model

    model, header = load_model(files["model"], tg.load(CARD_TASK))
    del header["graph_text"]
    save_model(tmp_path / "nogt.pt", model, header)
    code, _, err = run(capsys, "evaluate", tmp_path / "nogt.pt", "--demos", files["demos"])
    assert code == 2 and "the model's header holds no task graph (graph_text)" in err


def test_progress_names_the_model_header_of_bad_durations(files, tmp_path, capsys, monkeypatch):
    import taskgraph as tg
    from predictor.io import load_model, save_model

    no_stream(monkeypatch)
    model, header = load_model(files["model"], tg.load(CARD_TASK))
    header["action_frames"] = "abc"
    save_model(tmp_path / "bad.pt", model, header)
    code, _, err = run(capsys, "progress", CARD_TASK, "--model", tmp_path / "bad.pt", "--episodes", files["demos"])
    assert code == 2 and err.startswith(f"{tmp_path / 'bad.pt'}: error: the header's action_frames")


def test_intention_only_models_are_refused_for_adaptation_with_the_way_out(files, single_task_models, capsys,
                                                                           monkeypatch):
    no_stream(monkeypatch)
    model = single_task_models["intention"]
    for argv in (["progress", CARD_TASK, "--model", model, "--episodes", files["demos"]],  # nrls by default
                 ["evaluate", model, "--demos", files["demos"], "--adapt", "nrls"]):
        code, _, err = run(capsys, *argv)
        assert code == 2 and err.startswith(f"aog {argv[0]}: error: the model is intention-only (mode intention)")
        assert "use --adapt none" in err


@pytest.mark.parametrize("argv, clash", [
    (["--json", "OUT/same.png", "--plot", "OUT/same.png"], "--json OUT/same.png is also the path of --plot"),
    (["--json", "OUT/progress_timeline.png"],  # the timeline's default is beside the JSON, with this very name
     "--json OUT/progress_timeline.png is also the path of the timeline (--plot's default)"),
    (["--plot", "OUT/t.png", "--save-adapted", "OUT/./t.png"], "--save-adapted OUT/./t.png is also the path of --plot"),
    (["--plot", "-", "--save-adapted", "-"], "--save-adapted - is also the path of --plot"),  # a file named -
])
def test_progress_refuses_two_outputs_at_one_path_before_streaming(files, tmp_path, capsys, monkeypatch, argv, clash):
    no_stream(monkeypatch)
    argv = [a.replace("OUT", str(tmp_path)) for a in argv]
    code, _, err = run(capsys, *progress(files, "--episodes", files["demos"], *argv))
    assert code == 2 and f"aog progress: error: {clash.replace('OUT', str(tmp_path))}, which would be written" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("extra", [(), ("--adapt", "none")])
def test_evaluate_refuses_a_json_that_is_one_of_its_plots(files, tmp_path, capsys, monkeypatch, extra):
    no_stream(monkeypatch)
    name = "m-demos.adapt.png" if extra else "m-demos.confusion.png"
    code, _, err = run(capsys, "evaluate", files["model"], "--demos", files["demos"], "--plots", tmp_path,
                       "--json", tmp_path / name, *extra)
    plot = "the adaptation plot" if extra else "the confusion plot"
    assert code == 2 and f"error: --json {tmp_path / name} is also the path of {plot}, which would be" in err


def test_a_failed_json_keeps_the_plots_of_the_run_before(files, tmp_path, capsys, monkeypatch):
    import taskgraph.atomic

    plot, json_out = tmp_path / "t.png", tmp_path / "p.json"
    base = progress(files, "--episodes", files["demos"], "--plot", plot)
    assert run(capsys, *base, "--adapt", "none")[0] == 0
    before = plot.read_bytes()
    real = taskgraph.atomic.write_bytes

    def full_disk(path, data):
        if str(path) == str(json_out):
            raise OSError(28, "No space left on device", str(path))
        return real(path, data)

    monkeypatch.setattr(taskgraph.atomic, "write_bytes", full_disk)
    code, _, err = run(capsys, *base, "--json", json_out)  # adapting: another timeline
    assert code == 1 and f"{json_out}: error: No space left on device" in err
    assert plot.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["t.png"]
