"""Shared fixtures: a small task graph, seeding, the public Kinect data file; hypothesis's CI profile."""

from __future__ import annotations

import os
import random
from pathlib import Path

import numpy as np
import pytest

try:  # CI runs the property tests on a fixed seed, so that a run is reproducible and never fails on an
    # example no earlier run drew; a local run explores new examples (and replays failures from .hypothesis/).
    # Recent hypothesis loads such a profile itself when CI is set; this says so for every version.
    from hypothesis import HealthCheck, settings
except ImportError:  # only the property test files need it
    pass
else:
    settings.register_profile("ci", derandomize=True, database=None, deadline=None, print_blob=True,
                              suppress_health_check=[HealthCheck.too_slow])
    if os.environ.get("CI"):
        settings.load_profile("ci")

ROOT = Path(__file__).resolve().parents[1]
CARD_TASK = ROOT / "tasks" / "card_making.aog"
DEFAULT_KINECT = ROOT.parent / "shared" / "data" / "human_kinect_actorA.pkl"

SMALL_AOG = """
task small "A four-action task"
action a "A"
action b "B"
action c "C"
action back "Hand back"
c <- a & b
subtask ab "A and B" <- a & b
goal <- c
recur back after a
"""


@pytest.fixture
def small_graph():
    import taskgraph as tg

    return tg.parse(SMALL_AOG, "small.aog")


@pytest.fixture
def card_graph():
    import taskgraph as tg

    return tg.load(CARD_TASK)


@pytest.fixture
def seed():
    random.seed(0)
    np.random.seed(0)
    try:
        import torch

        torch.manual_seed(0)
    except ImportError:
        pass
    return 0


@pytest.fixture(scope="session")
def kinect_path() -> Path:
    """The public dataset file (AOG_KINECT_DATA, default ../shared/data/...).

    Skips when it is absent, except under AOG_REQUIRE_DATA=1 (set by .ci/run), where
    its absence is a failure: CI must run these tests.
    """
    path = Path(os.environ.get("AOG_KINECT_DATA", DEFAULT_KINECT))
    if not path.is_file():
        if os.environ.get("AOG_REQUIRE_DATA") == "1":
            pytest.fail(f"AOG_REQUIRE_DATA=1 but the Kinect data file is missing: {path}")
        pytest.skip(f"Kinect data file not found at {path}; set AOG_KINECT_DATA to run this test")
    return path


def run_cli(capsys, *argv):
    """Run ``aog ARGV...`` in-process; return (exit code, stdout, stderr)."""
    from aog.cli import main

    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def refused(capsys, *argv) -> str:
    """An argparse refusal of ``aog ARGV...``: exit 2; return stderr."""
    from aog.cli import main

    with pytest.raises(SystemExit) as stop:
        main([str(a) for a in argv])
    assert stop.value.code == 2
    return capsys.readouterr().err
