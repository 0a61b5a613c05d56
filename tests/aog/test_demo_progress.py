"""The main job and aog progress, end to end on a reduced size."""

from __future__ import annotations

import json
import stat

import numpy as np
import pytest

from aog.cli import main

from ..conftest import CARD_TASK  # noqa: TID252


@pytest.mark.slow
def test_demo_runs_end_to_end_small(tmp_path, capsys):
    import shlex

    out = tmp_path / "demo out"  # a space: the printed next-session line must quote it
    assert main(["record", str(CARD_TASK), "--synthetic", "--episodes", "2", "-q", "--out", str(out / "demos")]) == 0
    (out / "demos" / "episodes" / "000001.npz").unlink()  # a damaged earlier demos/: replaced, not appended to
    (out / "new_person.adapted.pt").write_bytes(b"an earlier run's, for the model this one replaces")
    capsys.readouterr()
    code = main(["demo", "--out", str(out), "--train-episodes", "4", "--test-episodes", "1", "--train-seconds", "0.01",
                 "--epochs", "2"])
    text, err = capsys.readouterr()
    assert code == 0
    assert "warning: training stopped at the --train-seconds limit (0.01 s) after 1 of 2 epochs" in err
    assert "raise --train-seconds" in err and "compiling" not in err  # so small a run trains eagerly
    for name in ("card_making_graph.png", "training_curve.png", "timeline.png", "adaptation_error.png", "model.pt"):
        assert (out / name).stat().st_size > 1000, name
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["metrics"]) == {"none", "nrls"}
    assert "NRLS-PAA k=5 (neuron)" in text and "progress err" in text
    # the new person's adaptation, and the printed line of their next session, which carries on from it
    person = out / "new_person.adapted.pt"
    line = shlex.split(text.split("their next session carries on from it:\n", 1)[1].splitlines()[0])
    assert line[:2] == ["aog", "progress"] and line[-2:] == ["--adapted", str(person)]
    code = main([*line[1:], "--chain", "1", "--no-baseline", "--plot", str(tmp_path / "next.png")])
    assert code == 0 and f"carrying on from {person}" in capsys.readouterr().out


@pytest.mark.slow
def test_demo_cut_short_after_training_leaves_no_adaptation_of_the_old_model(tmp_path, capsys, monkeypatch):
    import predictor.online

    out = tmp_path / "demo"
    out.mkdir()
    (out / "new_person.adapted.pt").write_bytes(b"an earlier run's, for the model this run replaces")

    def cut(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(predictor.online.OnlinePipeline, "run_episode", cut)
    code = main(["demo", "--out", str(out), "--train-episodes", "2", "--test-episodes", "1", "--epochs", "1"])
    assert code == 130 and (out / "model.pt").is_file() and not (out / "new_person.adapted.pt").exists()


@pytest.mark.slow
@pytest.mark.parametrize("with_test", [True, False])
def test_demo_on_a_kinect_file_trains_on_chained_whole_task_episodes(tmp_path, capsys, with_test):
    from envs.dataset import load_dataset

    from ..predictor.test_cli import _kinect_file  # noqa: TID252

    data = _kinect_file(tmp_path / "kinect.pkl", test=with_test)
    out = tmp_path / "demo"
    train = 1 if with_test else 3  # with a test split, validation comes from the valid split: 1 is enough
    code = main(["demo", "--data", str(data), "--out", str(out), "--train-episodes", str(train), "--test-episodes",
                 "1", "--train-seconds", "4", "--epochs", "1"])
    assert code == 0, capsys.readouterr().err
    demos = load_dataset(out / "demos")  # what it trained on: whole-task episodes, not the single clips
    assert len(demos) == train and {e.kind for e in demos} == {"task"}
    source = json.loads((out / "summary.json").read_text())["source"]
    assert "train clips chained into whole-task episodes" in source
    assert ("test (actor B" if with_test else "valid (actor A: the file has no test split)") in source


@pytest.mark.slow
def test_progress_json_keys_and_bad_input(tmp_path, capsys):
    import taskgraph as tg
    from predictor.config import PredictorConfig
    from predictor.io import model_header, save_model
    from predictor.model import MultiTaskPredictor

    graph = tg.load(CARD_TASK)
    model = MultiTaskPredictor(PredictorConfig(hidden=8, classifier_hidden=8), len(graph.actions)).eval()
    save_model(tmp_path / "m.pt", model, model_header(graph, model))
    out_json = tmp_path / "p.json"
    code = main(["progress", str(CARD_TASK), "--model", str(tmp_path / "m.pt"), "--synthetic", "brisk", "--chain", "1",
                 "--adapt", "rls", "--off-graph", "--json", str(out_json)])
    assert code == 0
    result = json.loads(out_json.read_text())
    assert set(result["intention_accuracy"]) == {"raw", "masked", "filtered"}
    assert result["progress_mae_actions"] >= 0 and result["switch_latency_frames"] is not None
    assert result["recovery_frames"] is not None and "without_adaptation" in result
    assert (tmp_path / "progress_timeline.png").stat().st_size > 1000
    code = main(["progress", str(CARD_TASK), "--model", str(tmp_path / "m.pt"), "--synthetic", "nobody"])
    err = capsys.readouterr().err
    assert code == 2 and "aog progress: error: --synthetic: unknown subject 'nobody'; choose one of" in err


@pytest.mark.parametrize("option, message", [
    ("weight", "expected KEY=VALUE with KEY one of weight, decision_weight, escape, floor, phases; got 'weight'"),
    ("temperature=2", "expected KEY=VALUE with KEY one of weight"),
    ("weight=heavy", "weight must be a number; got 'heavy'"),
    ("phases=2.5", "phases must be a whole number; got '2.5'"),
])
def test_progress_refuses_a_malformed_decoder_option(option, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["progress", str(CARD_TASK), "--model", "m.pt", "--synthetic", "brisk", "--decoder", option])
    assert exc.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["progress", str(CARD_TASK), "--model", "m.pt", "--synthetic", "brisk", "--chain", "0"],
    ["demo", "--test-episodes", "0"],
    ["demo", "--train-episodes", "-1"],
    ["demo", "--epochs", "many"],
])
def test_counts_below_one_are_refused_before_any_work(argv, capsys):
    # --chain 0 used to end in an internal error, and demo's counts only failed after recording and training
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2 and "expected a positive integer" in capsys.readouterr().err


@pytest.mark.slow
def test_progress_decoder_options_reach_the_decoder(tmp_path, capsys, monkeypatch):
    import taskgraph as tg
    import taskgraph.decoder
    from predictor.config import PredictorConfig
    from predictor.io import model_header, save_model
    from predictor.model import MultiTaskPredictor

    graph = tg.load(CARD_TASK)
    model = MultiTaskPredictor(PredictorConfig(hidden=8, classifier_hidden=8), len(graph.actions)).eval()
    save_model(tmp_path / "m.pt", model, model_header(graph, model, action_frames=[20.0] * len(graph.actions)))
    seen = []
    real_init = taskgraph.decoder.GraphDecoder.__init__

    def spy(self, graph, **options):
        seen.append(options)
        real_init(self, graph, **options)

    monkeypatch.setattr(taskgraph.decoder.GraphDecoder, "__init__", spy)
    out_json = tmp_path / "p.json"
    args = ["progress", str(CARD_TASK), "--model", str(tmp_path / "m.pt"), "--synthetic", "brisk", "--chain", "1",
            "--adapt", "none", "--plot", str(tmp_path / "t.png")]
    code = main([*args, "--decoder", "weight=0.1", "--decoder", "phases=4", "--json", str(out_json)])
    assert code == 0
    assert seen and all(o["weight"] == 0.1 and o["phases"] == 4 and o["duration"] == [20.0] * 12 for o in seen)
    assert json.loads(out_json.read_text())["decoder"] == {"weight": 0.1, "phases": 4}
    code = main([*args, "--decoder", "weight=-1"])  # parsed, then refused by the decoder itself
    err = capsys.readouterr().err
    assert code == 2 and f"aog progress: error: the graph decoder of {CARD_TASK}: weight" in err


@pytest.mark.slow
def test_progress_repeat_plays_the_episodes_as_one_stream(tmp_path, capsys, monkeypatch):
    import taskgraph as tg
    from predictor.config import PredictorConfig
    from predictor.io import model_header, save_model
    from predictor.model import MultiTaskPredictor
    from predictor.online import OnlinePipeline

    graph = tg.load(CARD_TASK)
    model = MultiTaskPredictor(PredictorConfig(hidden=8, classifier_hidden=8), len(graph.actions)).eval()
    save_model(tmp_path / "m.pt", model, model_header(graph, model))
    resets, real_reset = [], OnlinePipeline.reset

    def spy(self, **options):
        resets.append(self.repeat)
        real_reset(self, **options)

    monkeypatch.setattr(OnlinePipeline, "reset", spy)
    args = ["progress", str(CARD_TASK), "--model", str(tmp_path / "m.pt"), "--synthetic", "brisk", "--chain", "3",
            "--adapt", "none", "--plot", str(tmp_path / "t.png"), "--json", str(tmp_path / "p.json")]
    assert main([*args, "--repeat"]) == 0
    result = json.loads((tmp_path / "p.json").read_text())
    assert result["repeat"] is True and result["executions_left"] == 2 and result["executions_counted"] >= 0
    assert resets == [True, True]  # the pipeline's own, and the first episode's: none between the episodes
    assert "one stream (--repeat): the decoder counted" in capsys.readouterr().out
    resets.clear()
    assert main(args) == 0
    assert resets == [False] * 4 and "executions_counted" not in json.loads((tmp_path / "p.json").read_text())


def test_progress_help_states_the_decoders_own_defaults():
    import argparse
    import inspect
    import re

    from aog.commands.progress import DECODER_KEYS, add_arguments
    from taskgraph.decoder import GraphDecoder

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    text = next(a.help for a in parser._actions if "--decoder" in a.option_strings)
    stated = {key: float(value) for key, value in re.findall(r"(\w+) (?:\([^)]*?)?\(?default ([0-9.e-]+)\)", text)}
    defaults = inspect.signature(GraphDecoder.__init__).parameters
    assert set(stated) == set(DECODER_KEYS)
    assert all(stated[key] == float(defaults[key].default) for key in DECODER_KEYS)


def test_demo_rerun_saves_the_episodes_it_trains_on(tmp_path, capsys, monkeypatch):
    # a second run into the same folder used to report its own episodes but keep the first run's on disk
    import predictor.train
    import taskgraph as tg
    from envs.dataset import load_dataset, open_writer
    from envs.synthetic import synthesize_episodes

    graph = tg.load(CARD_TASK)
    out = tmp_path / "demo"
    with open_writer(out / "demos", graph) as writer:  # what an earlier run left
        for ep in synthesize_episodes(graph, subject="steady", episodes=2, seed=0):
            writer.append(ep)
    trained = []

    class Stop(Exception):
        exit_code = 3

    def train_model(episodes, *args, **kwargs):  # the demos are written before training: stop there
        trained.extend(episodes)
        raise Stop("stopped before training")

    monkeypatch.setattr(predictor.train, "train_model", train_model)
    code = main(["demo", "--out", str(out), "--train-episodes", "3", "--test-episodes", "1", "--epochs", "1",
                 "--train-subject", "brisk"])
    text = capsys.readouterr().out
    assert code == 3 and len(trained) == 3
    saved = load_dataset(out / "demos", graph)
    assert f"3 episodes, {sum(e.frames for e in trained)} frames, in {out / 'demos'}" in text
    assert [(e.subject, e.frames) for e in saved] == [(e.subject, e.frames) for e in trained]
    assert {e.subject for e in saved} == {"brisk"}
    assert all((a.positions == b.positions).all() for a, b in zip(saved, trained))
    assert sorted(p.name for p in out.iterdir()) == ["card_making_graph.png", "demos"]  # no temporary folder left
    probe = tmp_path / "probe"
    probe.mkdir()  # the mode mkdir gives here, not mkdtemp's 0700
    assert stat.S_IMODE((out / "demos").stat().st_mode) == stat.S_IMODE(probe.stat().st_mode)


def test_progress_refuses_a_seed_past_the_bound_of_train_and_demo(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["progress", str(CARD_TASK), "--model", "m.pt", "--synthetic", "brisk", "--seed", str(2**64)])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "argument --seed: expected an integer in 0..9223372036854775807" in err


def test_the_timeline_error_is_a_moving_mean_of_the_scored_frames_only():
    """No zeros padded at the ends (a constant 50 cm^2 was drawn as 26.7 there), none for unscored frames."""
    from aog.commands.progress import moving_mean

    err = np.full(40, 50.0)
    err[[0, 10, 11]] = np.nan
    out = moving_mean(err)
    assert np.isnan(out[[0, 10, 11]]).all() and np.allclose(out[np.isfinite(err)], 50.0)
    ramp = np.arange(10.0)
    slow = [np.mean(ramp[max(0, i - 2): i + 3]) for i in range(10)]  # the mean within 2 frames either side
    assert np.allclose(moving_mean(ramp, width=5), slow)
    assert np.allclose(moving_mean(np.full(5, 50.0)), 50.0) and moving_mean(np.array([3.0])).tolist() == [3.0]
    assert np.allclose(moving_mean(ramp[:4]), ramp[:4].mean())  # shorter than the width: one mean of all


def test_live_playback_runs_at_the_model_rate_with_compute_time_included(monkeypatch, capsys):
    """--speed 1 plays a 30 Hz recording in its own time (it slept 1/20 s a frame on top of the work)."""
    from types import SimpleNamespace

    import taskgraph as tg
    from aog.commands import progress

    graph = tg.load(CARD_TASK)
    now = [0.0]
    slept = []
    monkeypatch.setattr(progress.time, "perf_counter", lambda: now[0])

    def sleep(seconds):
        slept.append(seconds)
        now[0] += seconds

    monkeypatch.setattr(progress.time, "sleep", sleep)
    out = SimpleNamespace(error_cm2=None, raw_intention=0, intention=0, progress=0.0, progress_with_current=0.0)

    def run_episode(ep, on_frame, reset):
        for t in range(ep.frames):
            now[0] += 0.01  # 10 ms of work a frame
            on_frame(out, t)

    pipe = SimpleNamespace(fps=30.0, tracker=SimpleNamespace(subtasks_satisfied=list), run_episode=run_episode)
    ep = SimpleNamespace(frames=90, labels=np.zeros(90, int), subject="s")
    progress._live(pipe, [ep], graph, speed=1.0)
    assert now[0] == pytest.approx(3.0, abs=0.05)  # 90 frames at 30 Hz
    assert max(slept) == pytest.approx(1 / 30 - 0.01)
    assert "episode" in capsys.readouterr().out


def test_live_into_a_pipe_closed_early_exits_141(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    import taskgraph as tg
    from predictor.config import PredictorConfig
    from predictor.io import model_header, save_model
    from predictor.model import MultiTaskPredictor

    graph = tg.load(CARD_TASK)
    model = MultiTaskPredictor(PredictorConfig(hidden=8, classifier_hidden=8), len(graph.actions)).eval()
    save_model(tmp_path / "m.pt", model, model_header(graph, model))
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    proc = subprocess.Popen([sys.executable, "-m", "aog", "progress", str(CARD_TASK), "--model", str(tmp_path / "m.pt"),
                             "--synthetic", "brisk", "--chain", "1", "--adapt", "none", "--live", "--plot",
                             str(tmp_path / "t.png")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    proc.stdout.close()  # rich's console exited with 1 on a closed pipe
    err = proc.stderr.read()
    assert proc.wait(timeout=300) == 141, err


@pytest.mark.slow
def test_progress_saves_a_persons_adapted_weights_and_starts_from_them(tmp_path, capsys):
    import torch

    import taskgraph as tg
    from predictor.config import PredictorConfig
    from predictor.io import _header_digest, load_adaptation, model_header, read_header, save_model, tensor_digest
    from predictor.model import MultiTaskPredictor

    graph = tg.load(CARD_TASK)
    for seed, name in ((0, "m.pt"), (1, "other.pt")):
        torch.manual_seed(seed)
        model = MultiTaskPredictor(PredictorConfig(hidden=8, classifier_hidden=8), len(graph.actions)).eval()
        save_model(tmp_path / name, model, model_header(graph, model))
    base = ["progress", str(CARD_TASK), "--model", str(tmp_path / "m.pt"), "--synthetic", "lefty", "--chain", "1",
            "--plot", str(tmp_path / "timeline.png")]
    person = tmp_path / "lefty.pt"
    assert main([*base, "--block", "tensor", "--no-baseline", "--save-adapted", str(person)]) == 0
    out = capsys.readouterr().out
    assert f"wrote {person} (the adapted encoder.weight_hh, " in out
    runs = {}
    for key, extra in (("trained", []), ("person", ["--adapted", str(person)])):
        code = main([*base, "--seed", "1", "--adapt", "none", *extra, "--json", str(tmp_path / f"{key}.json")])
        out, err = capsys.readouterr()
        assert code == 0, err
        assert (f"starting from the adapted weights in {person}" in out) == (key == "person")
        runs[key] = json.loads((tmp_path / f"{key}.json").read_text())
    assert runs["person"]["adapted_from"] == str(person) and runs["trained"]["adapted_from"] is None
    assert runs["person"]["intention_accuracy"] == runs["trained"]["intention_accuracy"]  # intention: trained weights
    assert runs["person"]["mse_cm2"] != pytest.approx(runs["trained"]["mse_cm2"], rel=1e-3)  # the path: the person's
    # continuing: the person's file may be the output too, replaced atomically
    assert main([*base, "--seed", "2", "--block", "tensor", "--no-baseline", "--adapted", str(person),
                 "--save-adapted", str(person)]) == 0
    capsys.readouterr()
    code = main([*base, "--model", str(tmp_path / "other.pt"), "--adapted", str(person)])
    err = capsys.readouterr().err
    assert code == 2 and f"{person}: error: these weights were adapted from another model" in err
    code = main([*base, "--adapted", str(tmp_path / "m.pt")])
    err = capsys.readouterr().err
    assert code == 2 and "it is a predictor model (give it to --model)" in err
    code = main([*base, "--adapt", "none", "--save-adapted", str(tmp_path / "x.pt")])
    err = capsys.readouterr().err
    assert code == 2 and "--save-adapted with --adapt none: nothing is adapted" in err
    saved = person.read_bytes()
    for option in ("--json", "--plot"):  # the weights would be saved, then written over by the JSON or the plot
        clash = tmp_path / f"clash{option}.png"
        code = main([*base, option, str(clash), "--save-adapted", str(clash)])
        err = capsys.readouterr().err
        assert code == 2 and f"--save-adapted {clash} is also the path of {option}, which would be written over" in err
        assert not clash.exists()
    code = main([*base, "--json", str(person), "--adapted", str(person)])
    err = capsys.readouterr().err
    assert code == 2 and "is an input of this command" in err and person.read_bytes() == saved
    weights, meta = load_adaptation(person, read_header(tmp_path / "m.pt"))
    meta["tensor_digest"] = tensor_digest({"encoder.weight_hh": weights["encoder.weight_hh"][:2]})
    meta.pop("state"), meta.pop("state_digest")  # no state section in this file
    meta["header_digest"] = _header_digest(meta)
    torch.save({"header": json.dumps(meta), "tensors": {"encoder.weight_hh": weights["encoder.weight_hh"][:2]}},
               tmp_path / "crafted.pt")  # a consistent file of the wrong shape: named by its file
    code = main([*base, "--adapted", str(tmp_path / "crafted.pt")])
    err = capsys.readouterr().err
    assert code == 2 and f"{tmp_path / 'crafted.pt'}: error: the adapted weight 'encoder.weight_hh' must have" in err


@pytest.mark.slow
def test_progress_carries_on_where_the_saved_stream_left_the_adaptor(tmp_path, capsys):
    import torch

    import taskgraph as tg
    from predictor.config import PredictorConfig
    from predictor.io import _header_digest, load_adaptor_state, model_header, read_header, save_model
    from predictor.model import MultiTaskPredictor

    graph = tg.load(CARD_TASK)
    torch.manual_seed(0)
    model = MultiTaskPredictor(PredictorConfig(hidden=8, classifier_hidden=8), len(graph.actions)).eval()
    save_model(tmp_path / "m.pt", model, model_header(graph, model))
    base = ["progress", str(CARD_TASK), "--model", str(tmp_path / "m.pt"), "--synthetic", "lefty", "--chain", "1",
            "--plot", str(tmp_path / "timeline.png"), "--no-baseline", "--block", "tensor"]
    person = tmp_path / "lefty.pt"
    assert main([*base, "--save-adapted", str(person)]) == 0
    assert "and where the stream left the adaptor: 0." in capsys.readouterr().out  # MB: W_hh's 192 x 192 P
    state = load_adaptor_state(person, read_header(tmp_path / "m.pt"))
    assert state.layout["block"] == "tensor" and state.summed > 0 and set(state.tensors) == {"P0"}
    runs = {}
    for key, extra in (("resumed", []), ("fresh", ["--fresh-state"]), ("other", ["--block", "neuron"])):
        code = main([*base, "--seed", "1", "--adapted", str(person), *extra, "--json", str(tmp_path / f"{key}.json")])
        out, err = capsys.readouterr()
        assert code == 0, err
        assert (f"carrying on from {person}" in out) == (key == "resumed")
        assert (f"starting from the adapted weights in {person}" in out) == (key != "resumed")
        assert ("block 'tensor' (this adaptor: 'neuron')" in err and "fresh adaptor state" in err) == (key == "other")
        runs[key] = json.loads((tmp_path / f"{key}.json").read_text())
        assert runs[key]["resumed"] == (key == "resumed")
    assert runs["resumed"]["mse_cm2"] != pytest.approx(runs["fresh"]["mse_cm2"], rel=1e-4)
    header = read_header(tmp_path / "m.pt")
    blob = torch.load(person, weights_only=True)
    meta = json.loads(blob["header"])
    meta["state"]["counters"]["unforgetting"] = -1  # a state that cannot be, in a consistent file: an error
    meta["header_digest"] = _header_digest(meta)
    torch.save({**blob, "header": json.dumps(meta)}, tmp_path / "odd.pt")
    code = main([*base, "--adapted", str(tmp_path / "odd.pt")])
    err = capsys.readouterr().err
    assert code == 2 and f"{tmp_path / 'odd.pt'}: error: the state's counters" in err
    from predictor.adapt import make_adaptor
    from predictor.io import save_adaptation

    stateless = tmp_path / "stateless.pt"  # a file without a state: a note, and the mean weights
    save_adaptation(stateless, make_adaptor("nrls", model, block="tensor", resume=state), header, state=False)
    code = main([*base, "--adapted", str(stateless)])
    out, err = capsys.readouterr()
    assert code == 0 and "holds no adaptor state" in err and f"starting from the adapted weights in {stateless}" in out
    code = main([*base, "--adapt", "none", "--adapted", str(person), "--fresh-state"])
    err = capsys.readouterr().err
    assert code == 0 and "--fresh-state applies only with --adapted and an adaptation method; ignored" in err
