"""The scripts in examples/ run on their own, in order, from an empty folder, as a user would run them."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SCRIPTS = sorted(EXAMPLES.glob("[0-9][0-9]_*.py"))
EXPECTED = {  # what each script leaves in examples-output/
    "01_author_a_task.py": ["make_tea.aog", "make_tea.png"],
    "02_record_demos.py": ["card_demos/dataset.yaml"],
    "03_train_predictor.py": ["card.pt"],
    "04_progress_from_intentions.py": [],
    "05_live_sensor.py": [],
    "06_keep_a_persons_weights.py": ["lefty.pt"],
}


def _run(script: Path, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(EXAMPLES.parent)}
    return subprocess.run([sys.executable, str(script)], cwd=cwd, env=env, capture_output=True, text=True,
                          check=False, timeout=300)


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_every_example_is_listed():
    assert [s.name for s in SCRIPTS] == sorted(EXPECTED)


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda s: s.name)
def test_every_example_says_where_it_writes(script):
    # One rule for all: outputs go to examples-output/ in the current folder (the runs below check it).
    docstring = ast.get_docstring(ast.parse(script.read_text()))
    assert "examples-output/ in the current folder" in " ".join(docstring.split())


def test_recording_twice_gives_the_same_dataset(tmp_path):
    script = EXAMPLES / "02_record_demos.py"
    first = _run(script, tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    assert "examples-output/card_demos: 20 episodes," in first.stdout
    written = _files(tmp_path / "examples-output" / "card_demos")
    second = _run(script, tmp_path)
    assert second.returncode == 0, second.stderr[-3000:]
    assert "already holds a recording" in second.stdout
    assert "examples-output/card_demos: 20 episodes," in second.stdout  # read again, not 40
    assert _files(tmp_path / "examples-output" / "card_demos") == written


def test_recording_refuses_to_replace_what_it_did_not_write(tmp_path):
    target = tmp_path / "examples-output" / "card_demos"
    target.parent.mkdir()
    target.write_text("a file of the user's")
    done = _run(EXAMPLES / "02_record_demos.py", tmp_path)
    assert done.returncode == 1
    assert "examples-output/card_demos: error: is a file, not a dataset folder" in done.stderr
    assert target.read_text() == "a file of the user's"


def test_authoring_twice_gives_the_same_files(tmp_path):
    script = EXAMPLES / "01_author_a_task.py"
    first = _run(script, tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    written = _files(tmp_path / "examples-output")
    second = _run(script, tmp_path)
    assert second.returncode == 0 and second.stdout == first.stdout
    assert _files(tmp_path / "examples-output").keys() == written.keys()
    assert _files(tmp_path / "examples-output")["make_tea.aog"] == written["make_tea.aog"]


@pytest.mark.slow
def test_examples_run_in_order_from_an_empty_folder(tmp_path):
    for script in SCRIPTS:
        done = _run(script, tmp_path)
        assert done.returncode == 0, f"{script.name} failed:\n{done.stderr[-3000:]}"
        assert done.stdout.strip(), f"{script.name} printed nothing"
        for name in EXPECTED[script.name]:
            assert (tmp_path / "examples-output" / name).is_file(), f"{script.name} did not write {name}"
        if script.name >= "04":  # they find the model 03 wrote into the same folder, and train none of their own
            assert "trained in" not in done.stdout, script.name
