"""The scripts in examples/ run on their own, in order, from an empty folder, as a user would run them."""

from __future__ import annotations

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
}


def test_every_example_is_listed():
    assert [s.name for s in SCRIPTS] == sorted(EXPECTED)


@pytest.mark.slow
def test_examples_run_in_order_from_an_empty_folder(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(EXAMPLES.parent)}
    for script in SCRIPTS:
        done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True,
                              check=False, timeout=300)
        assert done.returncode == 0, f"{script.name} failed:\n{done.stderr[-3000:]}"
        assert done.stdout.strip(), f"{script.name} printed nothing"
        for name in EXPECTED[script.name]:
            assert (tmp_path / "examples-output" / name).is_file(), f"{script.name} did not write {name}"
