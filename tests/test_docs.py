"""Every code example of README.md and docs/*.md works as the page shows it.

The fenced blocks are read from the pages themselves, so an edited example is tested as edited:

- ``python`` blocks run in a fresh namespace, in a temporary folder that holds ``tasks/`` (the pages'
  paths are relative to the checkout) and, for the blocks in ``NEEDS_MODEL``, a tiny trained ``card.pt``.
  What a block takes from the page around it (a name defined in an earlier block, a placeholder) is
  given by its ``PRELUDE``, and ``print(...)  # TEXT`` promises that TEXT is printed;
- ``$ aog ...`` transcripts run the command in-process and compare every printed line;
- an untagged block that starts with ``task`` is a ``.aog`` file: it must parse, and the transcript
  after it checks it under the name it gives;
- every other block is checked by the test named for it in ``CHECKED_BY``, or not run for the reason
  in ``NOT_RUN``; ``test_every_block_is_accounted_for`` fails on a block that is neither.
"""

from __future__ import annotations

import ast
import inspect
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from .conftest import CARD_TASK, run_cli

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```([\w-]*)[ \t]*\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)
HEADING = re.compile(r"^#{1,6} (.+)$", re.MULTILINE)
SHELLS = {"sh", "bash", "shell", "console"}


@dataclass(frozen=True)
class Block:
    page: str  # relative to the checkout: "README.md", "docs/environments.md"
    line: int  # the block's first line of code, 1-based
    lang: str
    text: str
    id: str  # page#heading-slug, ".2", ".3" for a heading's later blocks

    @property
    def kind(self) -> str:
        if self.lang == "python":
            return "python"
        if self.text.startswith("$ aog "):
            return "transcript"
        if self.lang in SHELLS:
            return "shell"
        if self.lang == "" and self.text.startswith("task "):
            return "aog"
        return "other"


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces as hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _blocks(path: Path) -> list[Block]:
    text = path.read_text(encoding="utf-8")
    headings = [(m.start(), _slug(m.group(1))) for m in HEADING.finditer(text)]
    blocks, seen = [], {}
    for m in FENCE.finditer(text):
        section = next((slug for start, slug in reversed(headings) if start < m.start()), "top")
        seen[section] = seen.get(section, 0) + 1
        name = path.relative_to(ROOT).as_posix()
        block_id = f"{name}#{section}" + (f".{seen[section]}" if seen[section] > 1 else "")
        blocks.append(Block(name, text[: m.start(2)].count("\n") + 1, m.group(1), m.group(2), block_id))
    return blocks


BLOCKS = [block for page in PAGES for block in _blocks(page)]
BY_ID = {block.id: block for block in BLOCKS}


def _of_kind(kind: str) -> list:
    return [pytest.param(b, id=b.id) for b in BLOCKS if b.kind == kind and b.id not in NOT_RUN]


#: Blocks that no test can run, with why (test_every_block_is_accounted_for holds this list to the pages).
NOT_RUN = {
    "README.md#quickstart": "make demo / make test install the venv and run the main job or the whole suite "
                            "(minutes); test_make_targets_exist checks that the targets exist",
}

#: Non-code blocks and the test that checks each against the code.
CHECKED_BY = {
    "docs/dataset-format.md#layout": "test_dataset_layout_is_what_record_writes",
    "docs/dataset-format.md#datasetyaml": "test_manifest_example_is_what_record_writes",
    "docs/environments.md#the-synthetic-human-model": "test_fit_table_is_what_the_benchmark_prints",
}

#: What a python block takes from the page around it rather than from its own lines.
PRELUDE = {
    "README.md#stream-an-environment-adapt-online.2": (
        "import numpy as np\n"
        "import taskgraph as tg\n"
        "graph = tg.load('tasks/card_making.aog')  # as in 'Parse a task and follow its progress'\n"
        "wrist_xyz_in_metres = np.array([0.10, -0.05, 0.60])  # a placeholder of the page\n"
    ),
}

#: Python blocks that load card.pt (what `aog train ... --out card.pt` writes) from the current folder.
NEEDS_MODEL = {"README.md#stream-an-environment-adapt-online.2"}

#: Files a transcript needs that its page does not show (the README shows only the error it gives).
TRANSCRIPT_FILES = {
    "chair.aog": (
        'task chair "Assemble a chair"\n'
        "action leg1\naction leg2\naction leg3\n"
        "attach_seat <- leg1 & leg_3\n"
        "action attach_seat\n"
        "goal <- attach_seat\n"
    ),
}


def _check_stream_block(ns):
    assert ns["obs"].shape == (6,)  # "obs: wrist position (m) and velocity (m/frame)"
    assert ns["info"]["history"].shape == (20, 6)


def _check_online_block(ns):
    out = ns["out"]  # "predicted path, raw/masked/decoded intention, progress"
    assert out.frame == 0 and out.progress == 0.0
    assert out.raw.shape == out.masked.shape == (len(ns["graph"].actions),)
    assert ns["pipe"].jumps == 0 and ns["pipe"].out_of_reach == 0


def _check_episode_loop(ns):
    # "Termination: at the episode's last frame ... the task is complete there"
    assert ns["terminated"] and ns["info"]["progress"] == 1.0
    assert ns["info"]["frame"] == ns["info"]["frames"] - 1


def _check_arguments_block(ns):
    # the block shows every argument at its default: they must be the environment's defaults
    from envs.stream import TaskStreamEnv

    call = next(n for n in ast.walk(ast.parse(BY_ID["docs/environments.md#arguments"].text))
                if isinstance(n, ast.Call) and ast.unparse(n.func) == "gymnasium.make")
    shown = {k.arg: ast.literal_eval(k.value) for k in call.keywords if k.arg != "task"}
    defaults = {name: p.default for name, p in inspect.signature(TaskStreamEnv).parameters.items()
                if p.default is not inspect.Parameter.empty}
    assert shown == defaults


#: Checks of what a python block leaves in its namespace, beyond running without an error.
CHECKS = {
    "README.md#stream-an-environment-adapt-online": _check_stream_block,
    "README.md#stream-an-environment-adapt-online.2": _check_online_block,
    "docs/environments.md#environments": _check_episode_loop,
    "docs/environments.md#arguments": _check_arguments_block,
}


def test_every_block_is_accounted_for():
    for page in PAGES:  # every fence pairs up, so no block hides inside another
        fences = re.findall(r"^```", page.read_text(encoding="utf-8"), re.MULTILINE)
        assert len(fences) == 2 * len(_blocks(page)), page.name
    assert len(BLOCKS) >= 12  # what the pages held when this was written; fewer means the reader broke
    others = {b.id for b in BLOCKS if b.kind in ("other", "shell")}
    assert others == set(CHECKED_BY) | set(NOT_RUN)
    named = set(NOT_RUN) | set(CHECKED_BY) | set(PRELUDE) | set(NEEDS_MODEL) | set(CHECKS)
    assert named <= set(BY_ID), f"entries for blocks that no longer exist: {sorted(named - set(BY_ID))}"
    assert all(name in globals() for name in CHECKED_BY.values())


@pytest.fixture(scope="module")
def card_model(tmp_path_factory):
    """A tiny model of the card task trained for one epoch on two synthetic episodes, saved as card.pt."""
    import taskgraph as tg
    from envs.synthetic import synthesize_episodes
    from predictor.config import PredictorConfig, TrainConfig
    from predictor.io import model_header, save_model
    from predictor.online import action_frames
    from predictor.train import train_model

    graph = tg.load(CARD_TASK)
    episodes = synthesize_episodes(graph, subject="steady", episodes=2, seed=0)
    config = PredictorConfig(n_history=6, horizon=5, hidden=8, classifier_hidden=6, min_history=2)  # k=5 <= H
    train = TrainConfig(epochs=1, batch_size=256, compile="off")
    result = train_model(episodes, graph, config, train, quiet=True)
    path = tmp_path_factory.mktemp("model") / "card.pt"
    save_model(path, result.model, model_header(graph, result.model, train,
                                                action_frames=action_frames(episodes, graph).tolist()))
    return path


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """An empty folder with the checkout's tasks/, as the pages' relative paths expect; the current folder."""
    (tmp_path / "tasks").symlink_to(ROOT / "tasks", target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("block", _of_kind("python"))
def test_python_block(block, workdir, capsys, request):
    if block.id in NEEDS_MODEL:
        (workdir / "card.pt").symlink_to(request.getfixturevalue("card_model"))
    ns = {"__name__": "__docs__"}
    # running the pages' own examples is what this test is for; padded so that a traceback names the page's line
    exec(PRELUDE.get(block.id, ""), ns)  # noqa: S102
    exec(compile("\n" * (block.line - 1) + block.text, str(ROOT / block.page), "exec"), ns)  # noqa: S102
    printed = capsys.readouterr().out.splitlines()
    for promised in re.findall(r"^\s*print\(.*\)\s+#\s*(.+?)\s*$", block.text, re.MULTILINE):
        assert promised in printed, f"{block.page}:{block.line}: promised {promised!r}, printed {printed}"
    if block.id in CHECKS:
        CHECKS[block.id](ns)


@pytest.mark.parametrize("block", _of_kind("aog"))
def test_aog_block_parses(block):
    import taskgraph as tg

    graph = tg.parse(block.text, "page.aog")
    assert graph.actions


def _transcripts(block: Block) -> list[tuple[list[str], list[str]]]:
    """(argv after 'aog', printed lines) for each '$ aog ...' line of the block."""
    runs = []
    for line in block.text.splitlines():
        if line.startswith("$ "):
            runs.append((shlex.split(line[2:])[1:], []))
        else:
            runs[-1][1].append(line)
    return runs


@pytest.mark.parametrize("block", _of_kind("transcript"))
def test_transcript(block, workdir, capsys):
    page = [b for b in BLOCKS if b.page == block.page]
    shown = next((b.text for b in reversed(page[: page.index(block)]) if b.kind == "aog"), None)
    for argv, expected in _transcripts(block):
        for name in (a for a in argv if a.endswith(".aog") and not (workdir / a).exists()):
            (workdir / name).write_text(TRANSCRIPT_FILES.get(name, shown))
        code, out, err = run_cli(capsys, *argv)
        assert (out + err).splitlines() == expected
        assert code == (2 if any(": error: " in line for line in expected) else 0)  # README: 0 valid, 2 errors


def test_make_targets_exist():
    targets = set(re.findall(r"^([\w.-]+):", (ROOT / "Makefile").read_text(), re.MULTILINE))
    commands = [line.split("#")[0].split() for line in BY_ID["README.md#quickstart"].text.splitlines()]
    assert commands and all(words[0] == "make" and words[1] in targets for words in commands)


def _recorded(tmp_path, capsys) -> Path:
    out = tmp_path / "data"
    code, _, err = run_cli(capsys, "record", CARD_TASK, "--synthetic", "--episodes", "1", "--out", out, "-q")
    assert code == 0, err
    return out


def test_manifest_example_is_what_record_writes(tmp_path, capsys):
    import yaml

    import taskgraph as tg

    example = yaml.safe_load(BY_ID["docs/dataset-format.md#datasetyaml"].text)
    manifest_text = (_recorded(tmp_path, capsys) / "dataset.yaml").read_text()
    written = yaml.safe_load(manifest_text)
    assert list(example) == list(written)  # the keys, in the order the writer emits them
    assert example["graph_hash"] == written["graph_hash"] == tg.load(CARD_TASK).canonical_hash
    assert example["labels"].items() <= written["labels"].items()  # "labels shortened"
    for key in ("format_version", "task", "fps", "units", "frame", "joints"):
        assert example[key] == written[key], key
    assert list(example["episodes"][0]) == list(written["episodes"][0])
    episode_lines = [line for line in manifest_text.splitlines() if line.startswith("  - ")]
    assert episode_lines and all(line.startswith('  - {"file": "episodes/') for line in episode_lines)


def test_dataset_layout_is_what_record_writes(tmp_path, capsys):
    tree = BY_ID["docs/dataset-format.md#layout"].text
    folder = _recorded(tmp_path, capsys)
    names = re.findall(r"^\s*(\S+)", tree, re.MULTILINE)
    assert names[0] == "DIR/"
    shown = [n for n in names[1:] if n != "..."]
    assert shown == ["dataset.yaml", "episodes/", "000000.npz", "000001.npz"]
    assert (folder / "dataset.yaml").is_file() and (folder / "episodes" / "000000.npz").is_file()


@pytest.mark.data
def test_fit_table_is_what_the_benchmark_prints(kinect_path):
    table = BY_ID["docs/environments.md#the-synthetic-human-model"].text.splitlines()
    done = subprocess.run([sys.executable, str(ROOT / "bench" / "synthetic_fit.py"), "--kinect", str(kinect_path)],
                          capture_output=True, text=True, check=False, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.splitlines()[: len(table)] == table


def _cli_spans(text: str) -> list[str]:
    return re.findall(r"`(aog [^`]+)`", text)


def _subparser(words: list[str]):
    """The argparse parser of ``aog WORDS...`` (as deep as the words name subcommands) and the words left."""
    import argparse

    from aog.cli import _parser

    parser = _parser()
    while words:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or words[0] not in subs[0].choices:
            break
        parser, words = subs[0].choices[words[0]], words[1:]
    return parser, words


def test_every_aog_option_in_the_pages_exists():
    # each `aog SUB ... --option` quoted in a page names options SUB has (fragments too: no full parse)
    spans = [s for page in PAGES for s in _cli_spans(page.read_text(encoding="utf-8"))]
    assert len(spans) >= 20
    for span in spans:
        parser, _ = _subparser(shlex.split(span)[1:])
        known = {o for action in parser._actions for o in action.option_strings}
        for option in re.findall(r"(?<![\w-])(--?[a-z][\w-]*)", span.split(" ", 1)[1]):
            assert option in known, f"`{span}`: {parser.prog} has no option {option}"


def test_readme_command_table_parses():
    # the first column of the README's command table: each command as shown, and without its [optional] part
    from aog.cli import _parser

    rows = [line for line in (ROOT / "README.md").read_text().splitlines() if line.startswith("| `aog ")]
    commands = [span for row in rows for span in _cli_spans(row.split("|")[1])]
    assert len(commands) >= 12
    for command in commands:
        for variant in (re.sub(r"[\[\]]", "", command), re.sub(r"\s*\[[^\]]*\]", "", command)):
            args = _parser().parse_args(shlex.split(variant)[1:])
            assert args.command == variant.split()[1], variant
