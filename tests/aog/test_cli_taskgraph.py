"""CLI tests for check, query and draw: exit codes, JSON, and errors without tracebacks."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

from aog.cli import main

from ..conftest import CARD_TASK
from ..conftest import run_cli as run


def test_check_json_on_the_card_task(capsys):
    code, out, err = run(capsys, "check", "--json", str(CARD_TASK))
    assert code == 0 and err == ""
    info = json.loads(out)
    assert info["task"] == "card_making" and info["plans"] == 1 and info["executions"] == 25088
    assert info["actions"][0] == "take_card" and info["labels"]["bring_back"] == 11
    assert info["recurring"] == ["bring_back"] and info["subtasks"] == ["form_base", "stick_on", "write_wishes"]


def test_check_reports_every_file_and_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.aog"
    bad.write_text("task t\naction a\ngoal <- b\n")
    code, out, err = run(capsys, "check", str(CARD_TASK), str(bad))
    assert code == 2
    assert "card_making.aog: ok: task 'card_making', 12 actions (1 recurring), 3 subtasks, 1 plan, 25088" in out
    assert f"{bad}:3:9: error: unknown name 'b' in the goal\n   3 | goal <- b\n     |         ^" in err


def test_check_json_names_each_file_and_keeps_the_failures_and_warnings(tmp_path, capsys):
    bad = tmp_path / "bad.aog"
    bad.write_text("task t\naction a\ngoal <- b\n")
    odd = tmp_path / "odd.aog"
    odd.write_text("task t\naction a\naction spare\ngoal <- a\n")  # spare: needed by no plan, a warning
    code, out, _ = run(capsys, "check", "--json", str(bad), str(odd))
    assert code == 2
    failed, passed = json.loads(out)
    assert failed["file"] == str(bad) and failed["ok"] is False
    assert failed["errors"] == [f"{bad}:3:9: error: unknown name 'b' in the goal\n   3 | goal <- b\n     |         ^\n"
                                "  hint: declare it with 'action' or 'subtask'"]
    assert passed["file"] == str(odd) and passed["ok"] is True and passed["executions"] == 1
    assert len(passed["warnings"]) == 1 and "'spare' is not needed by any plan" in passed["warnings"][0]
    code, out, _ = run(capsys, "check", "--json", str(bad))
    assert code == 2 and json.loads(out)["ok"] is False  # one file: one object, failed or not
    code, out, _ = run(capsys, "check", str(odd))
    assert "task 't', 2 actions (0 recurring), 0 subtasks, 1 plan, 1 execution\n" in out


def test_check_warns_when_the_graph_decoder_cannot_follow_the_task(tmp_path, capsys):
    wide = tmp_path / "wide15.aog"  # 15 independent actions: 2^15 done sets x 15 actions x 8 phases
    wide.write_text("task wide15\n" + "".join(f"action a{i}\n" for i in range(15))
                    + "goal <- " + " & ".join(f"a{i}" for i in range(15)) + "\n")
    code = main(["check", str(wide), str(CARD_TASK)])
    out, err = capsys.readouterr()
    assert code == 0 and f"{wide}: ok:" in out
    assert (f"{wide}: warning: the graph decoder (aog progress, predictor.online.OnlinePipeline) would need 3932160 "
            "states with its default 8 phases, more than its limit of 2000000") in err
    assert "--decoder phases=4 or fewer" in err and str(CARD_TASK) not in err  # the card task: no warning


def test_check_warnings_go_to_stderr_and_exit_0(tmp_path, capsys):
    warn = tmp_path / "w.aog"
    warn.write_text("task t\naction a\naction b\ngoal <- a\n")
    code, out, err = run(capsys, "check", str(warn))
    assert code == 0 and "warning: action 'b' is not needed by any plan" in err and "ok" in out


@pytest.mark.parametrize("content,message", [
    (b"", "error: empty file"),
    (b"\xff\xfe\x00", "error: not UTF-8"),
    (b"task t\naction task\n", "error: 'task' is a keyword"),
    (b"task t action a goal <- " + b"(a & (a | " * 80 + b"a" + b"))" * 80, "error: expression nested"),
])
def test_check_bad_files_exit_2_without_traceback(tmp_path, capsys, content, message):
    path = tmp_path / "x.aog"
    path.write_bytes(content)
    code, out, err = run(capsys, "check", str(path))
    assert code == 2 and message in err and "Traceback" not in err and err.startswith(str(path))


def test_check_missing_file(tmp_path, capsys):
    code, _, err = run(capsys, "check", str(tmp_path / "none.aog"))
    assert code == 2 and err.strip() == f"{tmp_path / 'none.aog'}: error: cannot read the file: No such file or directory"


def test_query_json_states(capsys):
    code, out, _ = run(capsys, "query", str(CARD_TASK), "--done", "", "--json")
    state = json.loads(out)
    assert code == 0 and state["progress"] == 0.0 and state["complete"] is False
    assert state["allowed_next"] == ["take_card", "take_red_sharpie", "take_baymax", "take_scissors", "take_glue",
                                     "take_black_sharpie"]
    code, out, _ = run(capsys, "query", str(CARD_TASK), "--done", "take_card,bring_back,1,11,draw_lines", "--json")
    state = json.loads(out)
    assert state["subtasks_satisfied"] == ["form_base"] and state["progress"] == pytest.approx(3 / 11)
    assert state["violations"] == []


def test_query_reports_violations_and_refuses_unknown_actions(capsys):
    code, out, _ = run(capsys, "query", str(CARD_TASK), "--done", "draw_lines", "--json")
    (violation,) = json.loads(out)["violations"]
    assert code == 0 and violation["action"] == "draw_lines" and "missing take_card, take_red_sharpie" in violation["reason"]
    code, _, err = run(capsys, "query", str(CARD_TASK), "--done", "take_card,fly")
    assert code == 2 and "card_making.aog: error: --done: 'fly' is not an action of task 'card_making'" in err


def test_query_readable_summary(capsys):
    code, out, _ = run(capsys, "query", str(CARD_TASK), "--done", "take_card")
    assert code == 0 and "progress  [###" in out and "next      bring_back" in out and "[ ] Form the base" in out


def test_query_shows_the_control_bytes_of_descriptions_as_visible_characters(tmp_path, capsys):
    path = tmp_path / "t.aog"
    path.write_text('task t "desc\x1b[31m"\naction a\nsubtask s "sub\x1b]0;title\x07" <- a\ngoal <- s\n')
    code, out, _ = run(capsys, "query", str(path), "--done", "a")
    assert code == 0 and "task      t: desc\u241b[31m\n" in out and "[x] sub\u241b]0;title\u2407" in out


def test_draw_dot(tmp_path, capsys):
    out_file = tmp_path / "g.dot"
    code, out, _ = run(capsys, "draw", str(CARD_TASK), "--dot", "-o", str(out_file))
    text = out_file.read_text()
    assert code == 0 and text.startswith('digraph "card_making"') and '"take_card" -> "&' in text
    assert out == f"wrote {out_file}\n"


def test_draw_refuses_to_write_over_its_own_task_file(tmp_path, capsys):
    task = tmp_path / "t.aog"
    task.write_text("task t\naction a\ngoal <- a\n")
    for extra in (["--dot"], []):
        code, _, err = run(capsys, "draw", str(task), *extra, "-o", str(task))
        assert code == 2 and "-o names the task file itself" in err
    assert task.read_text() == "task t\naction a\ngoal <- a\n"


def test_help_ends_with_examples(capsys):
    with pytest.raises(SystemExit) as info:
        main(["check", "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert out.rstrip().endswith("aog check --json tasks/card_making.aog")


def test_version_names_the_package_torch_and_python(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert re.fullmatch(r"aog \(aog-hrc \S+, torch \S+, Python \d+\.\d+\.\d+\)\n", out), out
    assert "unknown" not in out  # the test environment has both installed


def test_console_script_runs_without_importing_torch():
    probe = "import sys, aog.cli; aog.cli.main(['check', sys.argv[1]]); print('torch' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", probe, str(CARD_TASK)], capture_output=True, text=True, check=True)
    assert result.stdout.strip().endswith("False")


def test_query_does_not_call_a_goal_reached_out_of_order_complete(tmp_path, capsys):
    task = tmp_path / "tea.aog"
    task.write_text("task tea\naction cup\naction milk\naction lemon\naction stir\n"
                    "stir <- cup & (milk | lemon)\ngoal <- stir\n")
    code, out, _ = run(capsys, "query", str(task), "--done", "stir")
    assert code == 0
    assert "complete  no: the goal holds, but only through actions done out of order" in out
    assert "missing cup, milk (the least missing of 2 alternatives)" in out
    assert out.startswith("task      tea\n") and "subtasks" not in out  # no description, no subtasks: no blanks
    code, out, _ = run(capsys, "query", str(task), "--done", "cup,lemon,stir", "--json")
    state = json.loads(out)
    assert state["task"] == "tea" and state["done"] == ["cup", "lemon", "stir"] and state["complete"] is True
    code, out, _ = run(capsys, "query", str(task), "--done", "cup,lemon,stir")
    assert "complete  yes" in out


def test_an_output_pipe_closed_early_is_not_reported_as_success(tmp_path):
    import os
    from pathlib import Path

    bad = tmp_path / "bad.aog"
    bad.write_text("task t\naction a\ngoal <- b\n")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    proc = subprocess.Popen([sys.executable, "-m", "aog", "check", str(bad)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env)
    proc.stdout.close()  # closed before the interpreter has started: the error message cannot be written
    proc.stderr.close()
    assert proc.wait(timeout=120) == 141  # 128 + SIGPIPE, as a shell reports it; it exited 0 before
