"""The installed package, not only the checkout: a wheel must carry what the code reads at run time."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _setuptools_config() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_every_package_folder_is_listed():
    """The package list is written out (for the envs.tasks mapping): a new subpackage must be added to it."""
    listed = set(_setuptools_config()["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for root in ("taskgraph", "predictor", "envs", "aog")
             for p in (ROOT / root).rglob("__init__.py")}
    assert found | {"envs.tasks"} == listed


def test_bundled_tasks_are_package_data():
    config = _setuptools_config()
    assert config["package-dir"]["envs.tasks"] == "tasks"
    patterns = config["package-data"]["envs.tasks"]
    bundled = sorted(p.name for p in (ROOT / "tasks").iterdir() if p.is_file())
    assert bundled, "tasks/ holds the bundled task files"
    assert all(any(Path(name).match(pat) for pat in patterns) for name in bundled), (bundled, patterns)


def test_an_installed_wheel_runs_the_card_task(tmp_path):
    pytest.importorskip("setuptools", minversion="68")
    # built from a copy: setuptools reuses a checkout's build/ folder, which may hold files of an older layout
    source = tmp_path / "source"
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info")
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, source / name)
    for name in ("taskgraph", "predictor", "envs", "aog", "tasks"):
        shutil.copytree(ROOT / name, source / name, ignore=ignore)
    wheels = tmp_path / "wheels"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                            "-w", str(wheels), str(source)], capture_output=True, text=True, timeout=300, check=False)
    assert build.returncode == 0, build.stderr
    (wheel,) = wheels.glob("aog_hrc-*.whl")
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        z.extractall(site)
    for p in (ROOT / "tasks").iterdir():
        assert f"envs/tasks/{p.name}" in names
    assert "taskgraph/grammar.lark" in names

    # A fresh interpreter that sees only the unpacked wheel (not the checkout): the card environment,
    # the synthetic layout and the default task of aog demo / aog reproduce all resolve inside it.
    script = (
        "import envs, gymnasium as gym\n"
        "from predictor.reproduce import default_task_path\n"
        "from envs.synthetic import default_layout_path\n"
        "import taskgraph as tg\n"
        "print(envs.CARD_TASK)\n"
        "print(default_task_path())\n"
        "print(default_layout_path(tg.parse(envs.CARD_TASK.read_text())))\n"
        "obs, info = gym.make('aog/CardMaking-v0').reset(seed=0)\n"
        "print(obs.shape)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    run = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=120, check=False)
    assert run.returncode == 0, run.stderr
    card, default, layout, shape = run.stdout.split("\n")[:4]
    assert Path(card) == Path(default) == site / "envs" / "tasks" / "card_making.aog"
    assert Path(layout) == site / "envs" / "tasks" / "card_making.layout.yaml"
    assert shape == "(6,)"
    check = subprocess.run([sys.executable, "-m", "aog", "check", card], cwd=tmp_path, env=env, capture_output=True,
                           text=True, timeout=120, check=False)
    assert check.returncode == 0 and ": ok: task 'card_making'" in check.stdout, check.stdout + check.stderr
