"""aog train, demo, bench and reproduce: bad options and outputs refused up front, old outputs kept, --quiet."""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest

import taskgraph as tg
from predictor.config import usable_cpus

from ..conftest import CARD_TASK, refused
from ..conftest import run_cli as run
from ..predictor.conftest import make_episode

TINY = ["--hidden", "8", "--epochs", "1", "--seed", "1", "--min-history", "5", "--compile", "off"]
OLD_MODEL = b"the old model, which a failed run must keep"




@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """A dataset folder of 3 synthetic card-making episodes."""
    import taskgraph as tg
    from envs.dataset import open_writer
    from envs.synthetic import synthesize_episodes

    graph = tg.load(CARD_TASK)
    root = tmp_path_factory.mktemp("demos") / "card"
    with open_writer(root, graph) as writer:
        for ep in synthesize_episodes(graph, subject="steady", episodes=3, seed=0):
            writer.append(ep)
    return root


def _dataset(path, episodes):
    import taskgraph as tg
    from envs.dataset import open_writer

    with open_writer(path, tg.load(CARD_TASK)) as writer:
        for ep in episodes:
            writer.append(ep)
    return path


# 1, 2: every output is checked before training, and the model is written last
@pytest.mark.parametrize("folder", ["m.curve.png", "m.config.yaml", "m.pt"])
def test_train_refuses_an_output_that_is_a_folder_before_training(tmp_path, demos, capsys, folder):
    out = tmp_path / "c3" / "m.pt"
    out.parent.mkdir()
    if folder != "m.pt":
        out.write_bytes(OLD_MODEL)
    (out.parent / folder).mkdir()
    code, stdout, err = run(capsys, "train", CARD_TASK, "--demos", demos, "--out", out, *TINY)
    assert code == 2 and f"{out.parent / folder}: error: is a folder" in err
    assert "training a" not in err and stdout == ""  # refused before any work
    if folder != "m.pt":
        assert out.read_bytes() == OLD_MODEL


def test_train_refuses_an_output_under_a_file(tmp_path, demos, capsys):
    (tmp_path / "plain").write_text("")
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", demos, "--out", tmp_path / "plain" / "m.pt", *TINY)
    assert code == 2 and "cannot be created" in err and "training a" not in err


def test_train_that_fails_writing_a_side_file_keeps_the_old_model(tmp_path, demos, capsys, monkeypatch):
    import predictor.train

    def fail(*args, **kwargs):
        raise PermissionError(13, "cannot be written", str(tmp_path / "m.curve.png"))

    monkeypatch.setattr(predictor.train, "plot_training_curve", fail)
    out = tmp_path / "m.pt"
    out.write_bytes(OLD_MODEL)
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", demos, "--out", out, *TINY)
    assert code == 2 and "m.curve.png: error: cannot be written" in err
    assert out.read_bytes() == OLD_MODEL


def test_train_whose_model_cannot_be_saved_keeps_all_three_old_files(tmp_path, demos, capsys, monkeypatch):
    import torch

    def full_disk(obj, path, *args, **kwargs):  # what torch.save raises when the disk fills up
        Path(path).write_bytes(b"PK\x03\x04 half a model")
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 78720 vs 78608")

    out = tmp_path / "m.pt"
    old = {out: OLD_MODEL, tmp_path / "m.config.yaml": b"# the old config", tmp_path / "m.curve.png": b"old curve"}
    for path, data in old.items():
        path.write_bytes(data)
    monkeypatch.setattr(torch, "save", full_disk)
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", demos, "--out", out, *TINY)
    assert code == 1 and f"{out}: error: the write failed, is the disk full? (torch: [enforce fail" in err
    assert {path: path.read_bytes() for path in old} == old  # the curve and config are not the new run's either
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in old)  # no temp file left


def test_train_refuses_an_output_name_that_is_not_unicode(tmp_path, demos, capsys):
    err = refused(capsys, "train", CARD_TASK, "--demos", demos, "--out", str(tmp_path) + "/\udcff.pt", *TINY)
    assert "argument --out: " in err and "is not valid Unicode text" in err
    err = refused(capsys, "train", CARD_TASK, "--demos", demos, "--out", str(tmp_path) + "/\x1b[31mm.pt", *TINY)
    assert "argument --out: " in err and "holds a control character" in err and "\x1b[31m" not in err
    assert list(tmp_path.iterdir()) == []


def test_train_warns_when_validating_on_the_training_demos(tmp_path, demos, capsys):
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", demos, "--valid", Path(str(demos) + "/."), "--out",
                       tmp_path / "m.pt", *TINY)
    assert code == 0 and "warning: --valid" in err and "is the --demos dataset: early stopping then watches" in err


@pytest.mark.parametrize("name", ["m.curve.png", "m.config.yaml"])
def test_train_refuses_a_model_named_like_a_side_file(tmp_path, demos, capsys, name):
    (tmp_path / name).write_bytes(b"model m's own side file")
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", demos, "--out", tmp_path / name, *TINY)
    assert code == 2 and "is named like the" in err and "side file of a model" in err and "training a" not in err
    assert (tmp_path / name).read_bytes() == b"model m's own side file"


# 5: --quiet prints nothing on stderr; the results stay on stdout
def test_train_quiet_prints_only_the_results(tmp_path, demos, capsys):
    code, stdout, err = run(capsys, "train", CARD_TASK, "--demos", demos, "--out", tmp_path / "m.pt", *TINY)
    assert code == 0 and "training a multi model" in err
    code, stdout, err = run(capsys, "train", CARD_TASK, "--demos", demos, "--out", tmp_path / "q.pt", *TINY,
                            "--quiet")
    assert code == 0 and err == ""
    assert f"wrote {tmp_path / 'q.pt'}" in stdout and "validation intention accuracy" in stdout


# 4: option values
@pytest.mark.parametrize("argv, message", [
    (["--max-seconds", "nan"], "argument --max-seconds: expected a number of seconds > 0; got 'nan'"),
    (["--max-seconds", "inf"], "argument --max-seconds: expected a number of seconds > 0; got 'inf'"),
    (["--max-seconds", "-1"], "argument --max-seconds: expected a number of seconds > 0; got '-1'"),
    (["--threads", "0"], "argument --threads: expected a positive integer; got 0"),
    (["--seed", "-1"], "argument --seed: expected an integer >= 0; got '-1'"),
    (["--seed", str(2**64)], ("argument --seed: expected an integer in 0..9223372036854775807 (2**63 - 1); "
                              "got '18446744073709551616'")),
    (["--seed", str(2**63)], "argument --seed: expected an integer in 0..9223372036854775807"),
    (["--threads", "1000000"], "argument --threads: expected at most CPUS, the CPUs this process may use; got 1000000"),
])
def test_train_refuses_bad_option_values(tmp_path, demos, capsys, argv, message):
    from predictor.config import usable_cpus

    message = message.replace("CPUS", str(usable_cpus()))
    err = refused(capsys, "train", CARD_TASK, "--demos", demos, "--out", tmp_path / "m.pt", *TINY, *argv)
    assert f"aog train: error: {message}" in err and not (tmp_path / "m.pt").exists()


@pytest.mark.parametrize("argv, message", [
    (["--lr", "0"], "lr must be a number > 0 (the paper uses 0.01); got 0.0"),
    (["--ema-decay", "1"], "ema_decay must be in [0, 1) (0 turns the weight average off); got 1.0"),
    (["--hidden", "0"], "hidden must be an integer >= 1"),
    (["--hidden", "1000000"], "hidden must be at most 1024 (the paper's is 64); got 1000000"),  # not 12 TB asked
])
def test_train_refuses_bad_config_values_from_flags(tmp_path, demos, capsys, argv, message):
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", demos, "--out", tmp_path / "m.pt", *TINY, *argv)
    assert code == 2 and err.startswith(f"aog train: error: {message}") and "Traceback" not in err
    assert not (tmp_path / "m.pt").exists()


@pytest.mark.parametrize("text, argv, message", [
    ("model: 5\n", [], "model must be a mapping of keys (e.g. model: {...}); got 5"),
    ("model: abc\n", [], "model must be a mapping of keys (e.g. model: {...}); got 'abc'"),
    ("train: [1, 2]\n", [], "train must be a mapping of keys (e.g. train: {...}); got [1, 2]"),
    ("gamma: abc\n", [], "gamma must be in (0, 1) (the paper uses 0.5); got 'abc'"),
    ('gamma: "0.5"\n', [], "gamma must be in (0, 1) (the paper uses 0.5); got '0.5'"),
    ("augment: 5\n", [], "augment must be a mapping of AugmentConfig keys"),
    ("augment: 5\n", ["--no-augment"], "augment must be a mapping of AugmentConfig keys"),
    ("augment: null\n", [], "augment must be a mapping of AugmentConfig keys"),
    ("augment: null\n", ["--augment"], "augment must be a mapping of AugmentConfig keys"),
    ('augment: {enabled: "no"}\n', [], "augment.enabled must be true or false; got 'no'"),
    ("train:\n  augment:\n    valid: 1\n", [], "augment.valid must be true or false; got 1"),
    ("threads: 100000000\n", [], "threads must be at most CPUS, the CPUs this process may use"),
    ("seed: 18446744073709551616\n", [], "seed must be an integer in 0..9223372036854775807 (2**63 - 1)"),
    ("n_history: 100000000\n", [], "n_history must be at most 1000 (the paper's is 20); got 100000000"),
    ("classifier_hidden: 10000000000\n", [], "classifier_hidden must be at most 1024 (the paper's is 64)"),
    ("augment: {translate_m: 1.0e+300}\n", [], "augment.translate_m is a distance in metres, at most 10; got 1e+300"),
    ("augment: {noise_m: 11}\n", [], "augment.noise_m is a distance in metres, at most 10; got 11"),
    ("augment: {rotate_deg: 181}\n", [], "augment.rotate_deg is an angle in degrees, at most 180; got 181"),
    ("augment: {up: [1.0e-320, 0, 0]}\n", [], "augment.up is a direction: its length must be in [1e-6, 1e6]"),
    ("augment: {up: [1.0e+308, 1.0e+308, 1.0e+308]}\n", [], "augment.up is a direction: its length must be in"),
])
def test_train_refuses_a_config_value_of_the_wrong_type(tmp_path, demos, capsys, monkeypatch, text, argv, message):
    import torch

    from predictor.config import usable_cpus

    monkeypatch.setattr(torch, "set_num_threads", lambda n: pytest.fail(f"torch.set_num_threads({n}) was called"))
    config = tmp_path / "c.yaml"
    config.write_text(text)
    code, stdout, err = run(capsys, "train", CARD_TASK, "--demos", demos, "--out", tmp_path / "m.pt", "--epochs", "1",
                            "--compile", "off", "--config", config, *argv)
    assert code == 2 and err.startswith(f"{config}: error: {message.replace('CPUS', str(usable_cpus()))}")
    assert "training a" not in err and stdout == "" and not (tmp_path / "m.pt").exists()


def test_threads_flag_overrides_a_config_saved_on_a_bigger_machine(tmp_path, demos, capsys):
    from predictor.io import read_header

    config = tmp_path / "big.yaml"
    config.write_text(f"threads: {usable_cpus() + 62}\n")  # saved where there were more CPUs
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", demos, "--out", tmp_path / "m.pt", *TINY,
                       "--config", config, "--threads", "1")
    assert code == 0, err
    assert read_header(tmp_path / "m.pt")["config"]["train"]["threads"] == 1


def test_train_refuses_a_config_file_that_is_not_text(tmp_path, demos, capsys):
    config = tmp_path / "c.yaml"
    config.write_bytes(b"\xff\xfe\n")
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", demos, "--out", tmp_path / "m.pt", *TINY,
                       "--config", config)
    assert code == 2 and err.startswith(f"{config}: error: not UTF-8 text") and "internal error" not in err


def test_train_refuses_an_output_that_is_one_of_its_inputs(tmp_path, demos, capsys):
    import shutil

    from envs.dataset import load_dataset

    copy = shutil.copytree(demos, tmp_path / "copy")
    valid = shutil.copytree(demos, tmp_path / "valid")
    task = shutil.copy(CARD_TASK, tmp_path / "card.aog")
    config = tmp_path / "c.yaml"
    config.write_text("epochs: 1\n")
    files = [copy / "dataset.yaml", valid / "episodes" / "000001.npz", Path(task), config]
    before = {path: path.read_bytes() for path in files}
    for out, extra in ((copy / "dataset.yaml", []), (valid / "episodes" / "000001.npz", ["--valid", valid]),
                       (task, []), (config, ["--config", config])):
        code, stdout, err = run(capsys, "train", task, "--demos", copy, "--out", out, *TINY, *extra)
        assert code == 2 and "error: is an input of this command" in err and "give another file name" in err, out
        assert "training a" not in err and stdout == ""
    assert {path: path.read_bytes() for path in files} == before
    assert len(load_dataset(copy)) == len(load_dataset(valid)) == 3
    # retraining with the config a run saved beside its model replaces both, as any rerun does
    saved = tmp_path / "m.config.yaml"
    saved.write_text("epochs: 1\n")
    code, _, err = run(capsys, "train", task, "--demos", copy, "--out", tmp_path / "m.pt", *TINY, "--config", saved)
    assert code == 0, err
    assert (tmp_path / "m.pt").exists() and "epochs: 1" in saved.read_text()


@pytest.fixture
def no_benchmark(monkeypatch):
    """Fail the test if a benchmark starts: a bad option must be refused before."""
    from aog.commands import bench

    def load(name):
        pytest.fail(f"the benchmark {name} started")

    monkeypatch.setattr(bench, "load_benchmark", load)


@pytest.mark.parametrize("argv, message", [
    (["online", "--frames", "0"], "aog bench online: error: --frames must be >= 1; got 0\n"),
    (["online", "--steps", "0"], "aog bench online: error: --steps must be in 1..10; got 0\n"),
    (["online", "--steps", "11"], "aog bench online: error: --steps must be in 1..10; got 11\n"),
    (["online", "--threads", "0"], ("aog bench online: error: --threads must be a comma-separated list of integers "
                                    ">= 1; got '0'\n")),
    (["online", "--threads", f"1,{usable_cpus() + 1}"],
     (f"aog bench online: error: --threads must be at most {usable_cpus()}, the CPUs this process may use; "
      f"got '1,{usable_cpus() + 1}'\n")),
    (["adapt", "--threads", f"{usable_cpus() + 1}"],
     f"aog bench adapt: error: --threads must be at most {usable_cpus()}"),
    (["adapt", "--samples", "0"], "aog bench adapt: error: --samples must be >= 1; got 0\n"),
    (["online", "--model", "m.pt"], "aog bench online: error: --model and --task go together"),
    (["online", "--task", "t.aog"], "aog bench online: error: --model and --task go together"),
])
def test_bench_refuses_bad_options_one_message_each(capsys, no_benchmark, argv, message):
    code, _, err = run(capsys, "bench", *argv)
    assert code == 2 and message in err
    assert err.startswith(f"usage: aog bench {argv[0]} ")  # as argparse reports a usage error
    assert err.count("error:") == 1


@pytest.mark.parametrize("argv", [["--seeds", "0"], ["--epochs", "0"], ["--threads", "0"]])
def test_reproduce_refuses_counts_below_one(tmp_path, capsys, argv):
    err = refused(capsys, "reproduce", "--data", tmp_path / "k.pkl", *argv)
    assert f"argument {argv[0]}: expected a positive integer; got 0" in err


def test_reproduce_checks_its_json_output_first(tmp_path, capsys):
    (tmp_path / "t.json").mkdir()
    code, _, err = run(capsys, "reproduce", "--data", tmp_path / "missing.pkl", "--json", tmp_path / "t.json")
    assert code == 2 and f"{tmp_path / 't.json'}: error: is a folder" in err and "missing.pkl" not in err


# 3: aog demo validates every option and input before writing anything
@pytest.mark.parametrize("argv, message", [
    (["--train-subject", "nobody"], ("aog demo: error: --train-subject must be one of steady, brisk, careful, lefty, "
                                     "shaky; got 'nobody'")),
    (["--test-subject", "nobody"], "aog demo: error: --test-subject must be one of"),
    (["--data", "MISSING"], "missing.pkl: error: no such file"),
    (["--train-episodes", "1"], ("aog demo: error: --train-episodes must be at least 2 when validation episodes "
                                 "are held out of them; got 1")),
])
def test_demo_refuses_bad_input_before_writing(tmp_path, capsys, argv, message):
    out = tmp_path / "X"
    argv = [str(tmp_path / "missing.pkl") if a == "MISSING" else a for a in argv]
    code, stdout, err = run(capsys, "demo", "--out", out, "--train-episodes", "2", "--test-episodes", "1",
                            "--epochs", "1", *argv)
    assert code == 2 and message in err
    assert stdout == "" and not out.exists()


@pytest.mark.parametrize("argv, message", [
    (["--train-seconds", "-5"], "argument --train-seconds: expected a number of seconds > 0; got '-5'"),
    (["--train-seconds", "nan"], "argument --train-seconds: expected a number of seconds > 0; got 'nan'"),
    (["--seed", "-1"], "argument --seed: expected an integer >= 0; got '-1'"),
    (["--seed", str(2**70)], ("argument --seed: expected an integer in 0..9223372036854775807 (2**63 - 1); "
                              "got '1180591620717411303424'")),
    (["--train-episodes", "0"], "argument --train-episodes: expected a positive integer; got 0"),
])
def test_demo_refuses_bad_option_values(tmp_path, capsys, argv, message):
    err = refused(capsys, "demo", "--out", tmp_path / "X", *argv)
    assert f"aog demo: error: {message}" in err and not (tmp_path / "X").exists()


def test_demo_refuses_outputs_it_cannot_write_before_writing(tmp_path, capsys):
    (tmp_path / "F").write_text("a file")
    code, stdout, err = run(capsys, "demo", "--out", tmp_path / "F", "--train-episodes", "2", "--epochs", "1")
    assert code == 2 and "cannot be created" in err and stdout == ""
    out = tmp_path / "X"
    (out / "demos").mkdir(parents=True)
    (out / "demos" / "junk.txt").write_text("")  # not a dataset: the demo cannot record there
    code, stdout, err = run(capsys, "demo", "--out", out, "--train-episodes", "2", "--epochs", "1")
    assert code == 2 and f"{out / 'demos'}: error: the folder is not empty" in err
    assert stdout == "" and sorted(p.name for p in out.iterdir()) == ["demos"]


def test_demo_refuses_inputs_that_it_would_overwrite(tmp_path, capsys):
    import shutil

    out = tmp_path / "X"
    out.mkdir()
    (out / "summary.json").write_text("not a pickle, but an input all the same")
    code, stdout, err = run(capsys, "demo", "--out", out, "--data", out / "summary.json", "--train-episodes", "2",
                            "--epochs", "1")
    assert code == 2 and f"{out / 'summary.json'}: error: is an input of this command" in err and stdout == ""
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    demos = _dataset(out / "demos", [])  # the demo replaces this folder: an input inside it would go with it
    task = shutil.copy(CARD_TASK, demos / "card.aog")
    code, stdout, err = run(capsys, "demo", "--out", out, "--task", task, "--train-episodes", "2", "--epochs", "1")
    assert code == 2 and f"aog demo: error: --task {task} is inside {demos}, which the demo replaces" in err
    assert stdout == "" and sorted(p.name for p in demos.iterdir()) == ["card.aog", "dataset.yaml"]


# 7: train's errors about the episodes name the dataset folder
def test_train_errors_about_the_episodes_name_the_folder(tmp_path, demos, capsys):
    empty = _dataset(tmp_path / "empty", [])
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", empty, "--out", tmp_path / "m.pt", *TINY)
    assert code == 2 and f"{empty}: error: no training episodes" in err
    short = _dataset(tmp_path / "short", [make_episode([0] * 8)])
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", demos, "--valid", short, "--out", tmp_path / "m.pt",
                       *TINY)
    assert code == 2 and f"{short}: error: the validation episodes give no windows" in err
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", short, "--out", tmp_path / "m.pt", *TINY)
    assert code == 2 and f"{short}: error: need at least 2 episodes to hold some out" in err
    assert not (tmp_path / "m.pt").exists()


# 6: the --help examples are valid invocations and chain: record -> train -> evaluate
def _examples(command: str) -> list[list[str]]:
    import importlib

    module = importlib.import_module(f"aog.commands.{command}")
    return [shlex.split(line.split(" > ")[0])[1:] for line in module.EXAMPLES]


@pytest.mark.parametrize("command", ["record", "train", "evaluate", "progress", "demo", "bench", "reproduce"])
def test_help_examples_parse(command):
    from aog.cli import _parser

    for argv in _examples(command):
        assert _parser().parse_args(argv).command == command


def _option(argv: list[str], name: str) -> str:
    return argv[argv.index(name) + 1]


def _options(command: str, name: str) -> set[str]:
    return {_option(argv, name) for argv in _examples(command) if name in argv}


def test_help_examples_chain_record_train_evaluate_progress():
    """Every dataset an example reads, a record example writes; every model, a train example."""
    recorded = _options("record", "--out")
    read = _options("train", "--demos") | _options("train", "--valid") | _options("evaluate", "--demos")
    read |= _options("progress", "--episodes")
    assert read and read <= recorded, read - recorded
    trained = _options("train", "--out")
    models = {argv[1] for argv in _examples("evaluate")} | _options("progress", "--model")
    assert models and models <= trained, models - trained
    assert {argv[1] for argv in _examples("train")} == {"tasks/card_making.aog"}
    kinect = _options("record", "--from-kinect")
    assert len(kinect) == 1 and _options("demo", "--data") | _options("reproduce", "--data") == kinect


def test_train_chain_help_and_behaviour_agree(tmp_path, demos, capsys):
    from aog.cli import _parser

    text = _parser()._subparsers._group_actions[0].choices["train"].format_help()
    assert "a dataset of task episodes only is refused" in " ".join(text.split())
    code, _, err = run(capsys, "train", CARD_TASK, "--demos", demos, "--chain", "3", "--out", tmp_path / "m.pt",
                       *TINY)
    assert code == 2 and f"{demos}: error: --chain needs action clips to chain" in err
    assert not (tmp_path / "m.pt").exists()


def test_demo_data_names_the_file_and_split_that_lack_an_action(tmp_path, capsys):
    import joblib

    from ..predictor.test_cli import _kinect_file

    data = _kinect_file(tmp_path / "k.pkl", test=True, clips_per_action=(1, 1, 1))
    splits = joblib.load(data)
    keep = [i for i, a in enumerate(splits["test"]["action"]) if a != 5]  # no cut_baymax to stream
    splits["test"] = {key: [values[i] for i in keep] for key, values in splits["test"].items()}
    joblib.dump(splits, data)
    code, _, err = run(capsys, "demo", "--data", data, "--out", tmp_path / "out", "--train-episodes", "1",
                       "--test-episodes", "1", "--epochs", "1")
    assert code == 2 and err.startswith(f"{data} (split 'test'): error: the dataset has no usable clip"), err
    assert "cut_baymax" in err


def test_train_chain_says_which_unrecorded_alternative_its_episodes_leave_out(tmp_path, capsys):
    import dataclasses

    from envs.dataset import open_writer

    task = tmp_path / "alt.aog"
    task.write_text("task alt\naction a\naction b\naction c\naction d\nb <- a\nc <- a\nd <- b | c\ngoal <- d\n")
    graph = tg.load(task)
    with open_writer(tmp_path / "clips", graph) as writer:
        for i, name in enumerate(["a", "b", "d"] * 3):  # no clip of c
            clip = make_episode([graph.labels[name]] * 30, seed=i)
            writer.append(dataclasses.replace(clip, kind="action"))
    code, _, err = run(capsys, "train", task, "--demos", tmp_path / "clips", "--chain", "4", "--out",
                       tmp_path / "m.pt", *[f for f in TINY if f != "--quiet"])
    assert code == 0, err
    assert (f"aog train: note: {tmp_path / 'clips'} has no usable clip of action(s) c: the chained episodes "
            "follow only executions without them") in err
    assert "has no frame of action" not in err  # --chain says it in its own words
    code, _, err = run(capsys, "train", task, "--demos", tmp_path / "clips", "--out", tmp_path / "m2.pt",
                       *[f for f in TINY if f != "--quiet"])
    assert code == 0 and (f"aog train: note: {tmp_path / 'clips'} has no frame of action(s) c: the model will not "
                          "learn to recognise them") in err
