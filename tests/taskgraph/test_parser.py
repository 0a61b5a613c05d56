"""Parser tests: every statement form, and every error of the spec with its exact message and caret."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

import taskgraph as tg
from taskgraph.model import GOAL, NodeKind

TEA = textwrap.dedent(
    """\
    # Making a cup of tea.
    task make_tea "Make a cup of tea"

    action take_cup       "Take a cup"
    action take_teabag    "Take a tea bag"
    action pour_water     "Pour hot water"
    action add_milk       "Add milk"
    action add_lemon      "Add lemon"
    action stir           "Stir"
    action take_back      "Bring the hand back"

    pour_water <- take_cup & take_teabag      # pour only once cup and bag are there
    stir       <- pour_water & (add_milk | add_lemon)
    add_milk   <- pour_water
    add_lemon  <- pour_water

    subtask prepare "Prepare the cup" <- take_cup & take_teabag
    goal <- stir

    recur take_back after take_cup, take_teabag
    """
)


def test_tea_example_builds_the_and_or_graph():
    g = tg.parse(TEA, "tea.aog")
    assert g.name == "make_tea" and g.description == "Make a cup of tea"
    assert g.actions[:3] == ("take_cup", "take_teabag", "pour_water")
    assert g.labels["take_back"] == 6
    assert g.recurring == ("take_back",) and g.node("take_back").triggers == ("take_cup", "take_teabag")
    assert g.recur_after == {"take_cup": "take_back", "take_teabag": "take_back"}
    assert g.subtasks == ("prepare",)
    # stir <- pour_water & (add_milk | add_lemon): an AND node whose inputs are pour_water and an OR node.
    (and_node,) = g.graph.predecessors("stir")
    assert g.graph.nodes[and_node]["kind"] is NodeKind.AND
    inputs = set(g.graph.predecessors(and_node))
    (or_node,) = inputs - {"pour_water"}
    assert g.graph.nodes[or_node]["kind"] is NodeKind.OR
    assert set(g.graph.predecessors(or_node)) == {"add_milk", "add_lemon"}
    # A single-name requirement is one edge, requirement -> dependent.
    assert list(g.graph.predecessors("add_milk")) == ["pour_water"]
    assert list(g.graph.predecessors(GOAL)) == ["stir"]
    assert g.graph.nodes["take_cup"]["description"] == "Take a cup"
    assert g.graph.graph["warnings"] == []


def test_explicit_labels_order_the_actions():
    g = tg.parse('task t\naction b = 5 "B"\naction a = 2\ngoal <- a & b\n')
    assert g.actions == ("a", "b") and g.labels == {"a": 2, "b": 5} and g.index == {"a": 0, "b": 1}
    assert g.resolve(5) == "b" and g.resolve("5") == "b" and g.resolve("a") == "a"
    with pytest.raises(tg.UnknownActionError, match=r"'c' is not an action of task 't'; expected one of: a \(=2\)"):
        g.resolve("c")
    assert g.resolve(" 2 ") == "a"
    for text in ("--2", "-2", "+2", "\u00b2", "\u0662", "\uff15", "2.0"):  # only ASCII digits are a label
        with pytest.raises(tg.UnknownActionError, match="is not an action of task 't'"):
            g.resolve(text)


def test_forward_references_precedence_and_comments():
    src = "task t # c\ngoal <- x | y & z # later names\nx <- y\naction x\naction y\naction z\n"
    g = tg.parse(src)
    # '&' binds tighter than '|': x | (y & z)
    assert g.expression(GOAL)[0] == "or"
    assert tg.is_satisfied(g, GOAL, ["x"]) and tg.is_satisfied(g, GOAL, ["y", "z"])
    assert not tg.is_satisfied(g, GOAL, ["y"]) and not tg.is_satisfied(g, GOAL, ["z"])
    assert g.precondition("x") == ("act", "y")


def test_string_escapes():
    g = tg.parse(r'task t "say \"hi\" \\ bye"' + "\naction a\ngoal <- a\n")
    assert g.description == 'say "hi" \\ bye'


def test_statements_need_no_newlines():
    g = tg.parse('task t action a action b b <- a goal <- b')
    assert g.actions == ("a", "b") and g.precondition("b") == ("act", "a")


def test_unneeded_action_is_a_warning():
    g = tg.parse("task t\naction a\naction b\ngoal <- a\n", "w.aog")
    (warning,) = g.graph.graph["warnings"]
    assert warning.render() == (
        "w.aog:3:8: warning: action 'b' is not needed by any plan\n"
        "   3 | action b\n"
        "     |        ^\n"
        "  hint: it will never be an allowed next action"
    )


# (snippet, the exact first diagnostic as rendered). Every error the spec lists is here.
ERRORS = [
    (  # a syntax error, with what was expected
        "task t\naction a\naction b\nb <- (a\ngoal <- b\n",
        "x.aog:5:1: error: missing ')': unexpected 'goal'\n   5 | goal <- b\n     | ^^^^\n  hint: expected ')'",
    ),
    (
        "task t\naction a\naction r\nrecur r after a,\ngoal <- a\n",
        "x.aog:5:1: error: trailing comma in the trigger list: unexpected 'goal'\n   5 | goal <- a\n     | ^^^^\n"
        "  hint: expected a name",
    ),
    (  # after two triggers the parser is in another state (it said "'goal' is a keyword")
        "task t\naction a\naction b\naction r\nrecur r after a, b,\ngoal <- a & b\n",
        "x.aog:6:1: error: trailing comma in the trigger list: unexpected 'goal'\n   6 | goal <- a & b\n"
        "     | ^^^^\n  hint: expected a name",
    ),
    (
        "task t\naction a\naction b\nb <- a &\ngoal <- b\n",
        "x.aog:5:1: error: an operator needs a name or '(' after it: unexpected 'goal'\n   5 | goal <- b\n"
        "     | ^^^^\n  hint: expected '(', a name",
    ),
    (
        'task t\naction a = "x"\ngoal <- a\n',
        "x.aog:2:12: error: '=' needs an integer label: unexpected '\"x\"'\n   2 | action a = \"x\"\n"
        "     |            ^^^\n  hint: expected an integer",
    ),
    (  # a name that is a keyword
        "task t\naction task\ngoal <- a\n",
        "x.aog:2:8: error: 'task' is a keyword and cannot be used as a name\n   2 | action task\n"
        "     |        ^^^^\n  hint: expected a name",
    ),
    (
        "task t\naction a\ngoal <- (a & after)\n",
        "x.aog:3:14: error: 'after' is a keyword and cannot be used as a name\n   3 | goal <- (a & after)\n"
        "     |              ^^^^^\n  hint: expected '(', a name",
    ),
    (
        'task t "abc\naction a\n',
        "x.aog:1:8: error: unterminated string (a string must close on its own line): unexpected character '\"'\n"
        "   1 | task t \"abc\n     |        ^\n"
        "  hint: a name is [A-Za-z_][A-Za-z0-9_]*, a string is double-quoted, '#' starts a comment",
    ),
    (  # an unknown name, with the closest declared name
        "task t\naction leg3\naction seat\nseat <- leg3 & leg_3\ngoal <- seat\n",
        "x.aog:4:16: error: unknown name 'leg_3' in the precondition of 'seat'\n   4 | seat <- leg3 & leg_3\n"
        "     |                ^^^^^\n  hint: did you mean 'leg3'?",
    ),
    (
        "task t\naction a\ngoal <- zzz\n",
        "x.aog:3:9: error: unknown name 'zzz' in the goal\n   3 | goal <- zzz\n     |         ^^^\n"
        "  hint: declare it with 'action' or 'subtask'",
    ),
    (  # a name declared twice
        "task t\naction a\nsubtask a <- a\ngoal <- a\n",
        "x.aog:3:9: error: 'a' is declared twice\n   3 | subtask a <- a\n     |         ^\n"
        "  hint: first declared as an action on line 2",
    ),
    (  # two actions with the same label
        "task t\naction a = 1\naction b = 1\ngoal <- a & b\n",
        "x.aog:3:12: error: label 1 is already used by 'a'\n   3 | action b = 1\n     |            ^",
    ),
    (  # a label too large for the int64 labels of recorded data
        "task t\naction a = 2147483648\naction b = 1\ngoal <- a & b\n",
        "x.aog:2:12: error: label 2147483648 is too large\n   2 | action a = 2147483648\n     |            ^^^^^^^^^^\n"
        "  hint: labels run from 0 to 2147483647",
    ),
    (  # explicit labels on some actions but not all
        "task t\naction a = 1\naction b\ngoal <- a & b\n",
        "x.aog:3:8: error: action 'b' has no label, but other actions have explicit labels\n   3 | action b\n"
        "     |        ^\n  hint: give every action '= INT', or none",
    ),
    (  # a precondition on a name that is not an action
        "task t\naction a\nsubtask s <- a\ns <- a\ngoal <- s\n",
        "x.aog:4:1: error: a precondition can only be given to an action; 's' is a subtask\n   4 | s <- a\n"
        "     | ^\n  hint: write: subtask s <- ...",
    ),
    (  # two preconditions for one action
        "task t\naction a\naction b\nb <- a\nb <- a\ngoal <- b\n",
        "x.aog:5:1: error: action 'b' has two preconditions\n   5 | b <- a\n     | ^\n"
        "  hint: the first is on line 4; join them with '&' or '|'",
    ),
    (  # a cycle, naming the actions on it
        "task t\naction a\naction b\naction c\na <- c\nb <- a\nc <- b | a\ngoal <- c\n",
        "x.aog:5:1: error: cycle: a <- c <- b <- a\n   5 | a <- c\n     | ^\n"
        "  hint: an action cannot (indirectly) require itself",
    ),
    (
        "task t\naction a\nsubtask s <- a & s\ngoal <- s\n",
        "x.aog:3:9: error: cycle: s <- s\n   3 | subtask s <- a & s\n     |         ^\n"
        "  hint: a subtask cannot (indirectly) require itself",
    ),
    (  # no goal
        "task t\naction a\n",
        "x.aog:2:8: error: the task has no goal\n   2 | action a\n     |        ^\n  hint: add: goal <- EXPR",
    ),
    (  # two goals
        "task t\naction a\ngoal <- a\ngoal <- a\n",
        "x.aog:4:1: error: a second goal\n   4 | goal <- a\n     | ^^^^\n  hint: the first is on line 3",
    ),
    (  # a recurring action used in an expression
        "task t\naction a\naction r\nrecur r after a\ngoal <- a & r\n",
        "x.aog:5:13: error: recurring action 'r' cannot be used in an expression\n   5 | goal <- a & r\n"
        "     |             ^\n  hint: it takes no part in preconditions, subtasks or the goal",
    ),
    (  # a recurring action given a precondition
        "task t\naction a\naction r\nr <- a\nrecur r after a\ngoal <- a\n",
        "x.aog:4:1: error: recurring action 'r' cannot have a precondition\n   4 | r <- a\n     | ^\n"
        "  hint: it happens right after its triggers",
    ),
    (  # a trigger that is not an action
        "task t\naction a\naction r\nsubtask s <- a\nrecur r after s\ngoal <- a\n",
        "x.aog:5:15: error: trigger 's' is not an action (it is a subtask)\n   5 | recur r after s\n"
        "     |               ^",
    ),
    (
        "task t\naction a\naction r\nrecur r after b\ngoal <- a\n",
        "x.aog:4:15: error: unknown name 'b' among the triggers of 'r'\n   4 | recur r after b\n"
        "     |               ^\n  hint: declare it with 'action' or 'subtask'",
    ),
    (  # task statement rules
        "",
        "x.aog:1:1: error: empty file: expected a 'task' statement\n   1 | \n     | ^\n"
        '  hint: start with: task NAME "description"',
    ),
    (
        "action a\ntask t\ngoal <- a\n",
        "x.aog:2:6: error: the 'task' statement must come first\n   2 | task t\n     |      ^",
    ),
    (
        "task t\ntask u\naction a\ngoal <- a\n",
        "x.aog:2:6: error: a second 'task' statement (the task is 't')\n   2 | task u\n     |      ^",
    ),
    (
        'task t "a\\n"\naction a\ngoal <- a\n',
        "x.aog:1:10: error: unknown escape '\\n' in a string\n   1 | task t \"a\\n\"\n     |          ^^\n"
        '  hint: only \\" and \\\\ are escapes',
    ),
]


@pytest.mark.parametrize("source,expected", ERRORS, ids=[e[1].split(": error: ")[1][:40] for e in ERRORS])
def test_error_message_and_caret(source, expected):
    with pytest.raises(tg.AogError) as info:
        tg.parse(source, "x.aog")
    assert info.value.diagnostics[0].render() == expected
    assert str(info.value).startswith(expected)


def test_every_problem_is_reported_at_once():
    src = "task t\naction a\naction a\ngoal <- b\n"
    with pytest.raises(tg.AogValidationError) as info:
        tg.parse(src, "x.aog")
    lines = [(d.line, d.message) for d in info.value.diagnostics]
    assert lines == [(3, "'a' is declared twice"), (4, "unknown name 'b' in the goal")]
    # A bad escape and a cycle too: before, they were reported only once the others were fixed.
    src = 'task t "a \\q"\naction a\naction b\na <- b & c\nb <- a\ngoal <- a\n'
    with pytest.raises(tg.AogValidationError) as info:
        tg.parse(src, "x.aog")
    lines = [(d.line, d.column, d.message) for d in info.value.diagnostics]  # in file order
    assert lines == [(1, 11, "unknown escape '\\q' in a string"), (4, 1, "cycle: a <- b <- a"),
                     (4, 10, "unknown name 'c' in the precondition of 'a'")]


def test_error_attributes_are_one_based_and_span_the_token():
    with pytest.raises(tg.AogValidationError) as info:
        tg.parse("task t\naction leg3\ngoal <- leg_3\n", "c.aog")
    err = info.value
    assert (err.filename, err.line, err.column, err.end_column) == ("c.aog", 3, 9, 14)
    assert err.hint == "did you mean 'leg3'?"


def test_deep_nesting_is_refused_with_a_location_not_a_crash():
    inner = "a"
    for _ in range(100):
        inner = f"(b | (a & {inner}))"
    with pytest.raises(tg.AogValidationError, match=r"x.aog:4:10: error: expression nested \d+ levels deep; at most 64"):
        tg.parse(f"task t\naction a\naction b\ngoal <- {inner}\n", "x.aog")


def test_deep_redundant_parentheses_parse_flat():
    depth = 50_000
    g = tg.parse("task t\naction a\ngoal <- " + "(" * depth + "a" + ")" * depth + "\n")
    assert g.expression(GOAL) == ("act", "a")


def test_long_lines_are_shown_as_a_window_around_the_caret():
    src = "task t\naction a\ngoal <- " + "a | " * 100 + "zz\n"
    with pytest.raises(tg.AogValidationError) as info:
        tg.parse(src, "x.aog")
    shown = info.value.diagnostics[0].render().splitlines()
    assert len(shown[1]) < 120 and shown[1].endswith("...")
    assert shown[2].index("^") == shown[1].index("zz")


def test_load_errors_name_the_file(tmp_path):
    missing = tmp_path / "nope.aog"
    with pytest.raises(tg.TaskGraphError, match=rf"{missing}: error: cannot read the file: No such file"):
        tg.load(missing)
    binary = tmp_path / "bin.aog"
    binary.write_bytes(b"task t\naction a \xff\xfe\ngoal <- a\n")
    with pytest.raises(tg.AogSyntaxError, match=r"bin.aog:2:10: error: not UTF-8: byte 0xff cannot be decoded"):
        tg.load(binary)
    nul = tmp_path / "nul.aog"
    nul.write_bytes(b"task t\x00\n")
    with pytest.raises(tg.AogSyntaxError, match=r"nul.aog:1:7: error: NUL byte: this is not a text file"):
        tg.load(nul)
    with pytest.raises(tg.TaskGraphError, match=r"cannot read the file"):
        tg.load(tmp_path)  # a folder


def test_load_accepts_a_utf8_signature_and_crlf_line_ends(tmp_path):
    path = tmp_path / "notepad.aog"
    path.write_bytes(b'\xef\xbb\xbftask t "T\xc3\xa9"\r\naction a "A"\r\ngoal <- a\r\n')
    graph = tg.load(path)
    assert graph.name == "t" and list(graph.actions) == ["a"]
    path.write_bytes(b"\xef\xbb\xbftask t\r\naction a\r\ngoal <- b\r\n")  # columns count from the text, not the BOM
    with pytest.raises(tg.AogValidationError, match=r"notepad.aog:3:9: error"):
        tg.load(path)
    path.write_bytes(b"task t\naction a\n\xef\xbb\xbfgoal <- a\n")  # elsewhere it is a stray character
    with pytest.raises(tg.AogSyntaxError, match=r"notepad.aog:3:1: error: unexpected character"):
        tg.load(path)


def test_old_mac_line_ends_are_located_on_their_own_lines(tmp_path):
    path = tmp_path / "mac.aog"
    path.write_bytes(b"task t\raction a\raction b\rb <- a & zz\rgoal <- b\r")
    with pytest.raises(tg.AogValidationError) as exc:
        tg.load(path)
    assert str(exc.value).startswith(f"{path}:4:10: error: unknown name 'zz' in the precondition of 'b'\n"
                                     "   4 | b <- a & zz\n     |          ^^\n")


def test_a_megabyte_of_garbage_fails_fast_with_a_location(tmp_path):
    import random
    import time

    rng = random.Random(0)
    junk = tmp_path / "junk.aog"
    junk.write_text("".join(rng.choice("ab &|()<-\n\"#=,0123@") for _ in range(1 << 20)))
    start = time.perf_counter()
    with pytest.raises(tg.AogError) as info:
        tg.load(junk)
    assert time.perf_counter() - start < 5.0  # a generous bound: it stops at the first bad token
    assert str(info.value).startswith(f"{junk}:")


def test_canonical_text_ignores_comments_layout_and_operand_order():
    a = tg.parse("task t\naction x\naction y\naction z\nz <- x & y\ngoal <- z\n")
    b = tg.parse("# other\ntask t  action x action y\n\naction z goal <- z\nz <- (y & x) # same\n")
    assert a.canonical_text == b.canonical_text and a.canonical_hash == b.canonical_hash
    c = tg.parse("task t\naction x\naction y\naction z\nz <- x | y\ngoal <- z\n")
    assert c.canonical_hash != a.canonical_hash


def test_canonical_text_ignores_the_order_of_recur_triggers(card_graph):
    text = Path(card_graph.source).read_text()
    line = next(x for x in text.splitlines() if x.startswith("recur bring_back after"))
    triggers = line.split(" after ")[1].split(", ")
    swapped = text.replace(line, "recur bring_back after " + ", ".join(reversed(triggers)))
    other = tg.parse(swapped)
    assert other.node("bring_back").triggers != card_graph.node("bring_back").triggers
    assert other.canonical_hash == card_graph.canonical_hash
    # a dataset or model stamped before the triggers were sorted still belongs to the file it came from
    old_text = other.canonical_text.replace(line.replace(", ".join(triggers), ", ".join(sorted(
        triggers, key=card_graph.labels.__getitem__))), "recur bring_back after " + ", ".join(reversed(triggers)))
    import hashlib

    old_hash = "sha256:" + hashlib.sha256(old_text.encode()).hexdigest()
    assert old_hash != other.canonical_hash and other.accepted_hashes == {other.canonical_hash, old_hash}
    assert card_graph.accepted_hashes == {card_graph.canonical_hash}  # declared in label order: one hash


def test_an_unneeded_action_with_many_alternatives_is_only_a_warning():
    n = 13  # x's precondition alone has 2^13 ways, but no plan needs x
    src = ("task t\naction c\naction x\n" + "".join(f"action a{i}\naction b{i}\n" for i in range(n))
           + "x <- " + " & ".join(f"(a{i} | b{i})" for i in range(n)) + "\n"
           + "goal <- c & (" + " | ".join(f"a{i}" for i in range(n)) + ")\n")
    g = tg.parse(src)
    assert len(tg.plans(g)) == n and tg.count_executions(g) == 2 * n
    assert any("'x' is not needed by any plan" in w.message for w in g.graph.graph["warnings"])


def chain(n: int) -> str:
    """n actions, each requiring the one before."""
    return ("task t\n" + "".join(f"action a{i}\n" for i in range(n))
            + "".join(f"a{i} <- a{i - 1}\n" for i in range(1, n)) + f"goal <- a{n - 1}\n")


def test_long_chains_of_preconditions_and_subtasks_parse_and_count():
    g = tg.parse(chain(1500))  # once a RecursionError past about 490
    assert tg.count_executions(g) == 1 and tg.sample_execution(g, 0) == [f"a{i}" for i in range(1500)]
    assert tg.progress(g, ["a0", "a1", "a2"]) == pytest.approx(3 / 1500)
    n = 1500
    subtasks = ("task t\naction a\n" + "".join(f"action b{i}\n" for i in range(1, n))
                + "".join(f"b{i} <- b{i - 1}\n" for i in range(2, n)) + "b1 <- a\nsubtask s0 <- a\n"
                + "".join(f"subtask s{i} <- s{i - 1} & b{i}\n" for i in range(n - 1, 0, -1)) + f"goal <- s{n - 1}\n")
    g = tg.parse(subtasks)  # declared last to first, so each expands the next: an '&' chain 1500 deep
    assert g.expression(GOAL)[0] == "and" and len(g.expression(GOAL)[1]) == n  # merged into one '&'
    assert tg.count_executions(g) == 1 and tg.is_satisfied(g, "s3", ["a", "b1", "b2", "b3"])
    assert not tg.is_satisfied(g, "s3", ["a", "b1", "b2"])


def test_requirements_nesting_too_deep_are_a_located_error():
    def alternating(n: int) -> str:  # each (s | b) & c step through a subtask adds two levels
        return ("task t\naction a\n" + "".join(f"action b{i}\naction c{i}\n" for i in range(n)) + "subtask s0 <- a\n"
                + "".join(f"subtask s{i} <- (s{i - 1} | b{i}) & c{i}\n" for i in range(1, n)) + f"goal <- s{n - 1}\n")

    with pytest.raises(tg.AogValidationError, match=r"deep.aog:\d+:9: error: this requirement nests more than 200 "
                       r"levels of alternating '&' and '\|'") as info:
        tg.parse(alternating(150), "deep.aog")
    assert "subtask s101 <-" in str(info.value)
    assert len(tg.plans(tg.parse(alternating(91)))) == 91  # 180 levels: fine


def test_card_task_round_trips_through_canonical_text(card_graph):
    again = tg.parse(card_graph.canonical_text)
    assert again.canonical_text == card_graph.canonical_text
    assert again.labels == card_graph.labels


def test_a_huge_name_gives_a_bounded_message_with_the_caret_under_the_shown_text():
    name = "x" * 5000
    with pytest.raises(tg.AogValidationError) as exc:
        tg.parse(f"task t\naction {name}\ngoal <- {name}y\n", "long.aog")
    head, source, caret, hint = str(exc.value).split("\n")
    assert head.startswith("long.aog:3:9: error: unknown name 'xxx") and head.endswith("...") and len(head) < 500
    assert len(caret) <= len(source) and caret.lstrip(" |").startswith("^")
    assert hint == "  hint: declare it with 'action' or 'subtask'"  # no suggestion for a name this long: it is slow


@pytest.mark.parametrize("source,expected", [
    ("task t\naction a = " + "1" * 4301 + "\ngoal <- a\n",  # int() refuses more than 4300 digits
     "x.aog:2:12: error: label 1111"),
    ("task t\n# a form feed \f in a comment\naction a\ngoal <- b\n",  # lark ends lines at \n only
     "x.aog:4:9: error: unknown name 'b' in the goal\n   4 | goal <- b\n     |         ^\n"),
    ('task t "a line separator \u2028 in a string"\naction a\ngoal <- b\n',
     "x.aog:3:9: error: unknown name 'b' in the goal\n   3 | goal <- b\n     |         ^\n"),
    ("task t\naction a\ngoal <-\n\n# notes at the end\n",  # the end comes right after the last token
     "x.aog:3:8: error: unexpected end of file\n   3 | goal <-\n     |        ^\n"),
    # a name left at the end of a line: the error is there, not at the next line's first token
    ("task t\naction a = 0x10\naction b = 1\ngoal <- a & b\n",
     "x.aog:2:13: error: unexpected 'x10'\n   2 | action a = 0x10\n     |             ^^^\n"
     "  hint: 'x10' ends line 2 but starts no statement: a label is decimal digits"),
    ("task t\naction a\naction b\naction r\nrecur r after a b\ngoal <- a & b\n",
     "x.aog:5:17: error: unexpected 'b'\n   5 | recur r after a b\n"),
], ids=["label of 4301 digits", "form feed", "line separator", "end after trailing comments", "hex label",
        "trigger without a comma"])
def test_errors_are_located_where_lark_counts(source, expected):
    with pytest.raises(tg.AogError) as info:
        tg.parse(source, "x.aog")
    assert info.value.diagnostics[0].render().startswith(expected)


def test_a_second_recur_statement_adds_triggers_and_a_repeated_trigger_is_a_warning():
    one = tg.parse("task t\naction a\naction b\naction r\nrecur r after a, b\ngoal <- a & b\n", "x.aog")
    two = tg.parse("task t\naction a\naction b\naction r\nrecur r after a\nrecur r after b\ngoal <- a & b\n",
                   "x.aog")
    assert one.recur_after == two.recur_after == {"a": "r", "b": "r"} and not two.graph.graph.get("warnings")
    again = tg.parse("task t\naction a\naction r\nrecur r after a, a\ngoal <- a\n", "x.aog")
    assert again.recur_after == {"a": "r"}
    (warning,) = again.graph.graph["warnings"]
    assert warning.render().startswith("x.aog:4:18: warning: 'a' is already a trigger of 'r'")
    with pytest.raises(tg.AogValidationError, match="'a' already triggers 'r'"):
        tg.parse("task t\naction a\naction r\naction q\nrecur r after a\nrecur q after a\ngoal <- a\n", "x.aog")


def test_a_bad_byte_is_located_in_characters_on_the_line_parse_counts(tmp_path):
    path = tmp_path / "x.aog"
    path.write_bytes('task t "café ééé '.encode() + b'\xff"\naction a\ngoal <- a\n')
    with pytest.raises(tg.AogSyntaxError) as info:
        tg.load(path)
    assert info.value.diagnostics[0].render().startswith(f"{path}:1:18: error: not UTF-8: byte 0xff")
    path.write_bytes(b'task t\raction a\raction b "\xff"\rgoal <- a\r')  # old Mac line ends
    with pytest.raises(tg.AogSyntaxError) as info:
        tg.load(path)
    assert info.value.diagnostics[0].render().startswith(f'{path}:3:11: error: not UTF-8: byte 0xff cannot be '
                                                        'decoded\n   3 | action b "')


def test_a_file_too_large_to_be_a_task_is_refused_unread(tmp_path):
    path = tmp_path / "big.aog"
    with open(path, "wb") as fh:
        fh.truncate(tg.parser.MAX_FILE_BYTES + 1)  # sparse: nothing written
    with pytest.raises(tg.TaskGraphError, match=r"big.aog: error: more than 16 MiB: not a .aog task file"):
        tg.load(path)


def test_only_the_first_unknown_names_get_a_suggestion():
    names = [f"action_{i}" for i in range(300)]
    text = "task t\n" + "".join(f"action {n}\n" for n in names) + "goal <- " + " & ".join(
        f"{n}x" for n in names) + "\n"
    with pytest.raises(tg.AogValidationError) as info:
        tg.parse(text, "x.aog")
    hints = [d.hint for d in info.value.diagnostics if "unknown name" in d.message]
    assert len(hints) == 300 and sum("did you mean" in h for h in hints) == tg.parser.MAX_SUGGESTIONS


def test_resolve_refuses_huge_numbers_with_an_unknown_action_error(card_graph):
    assert card_graph.resolve(np.int64(3)) == card_graph.resolve(" 3 ") == "take_baymax"
    for huge in (10**5000, "9" * 5000):
        with pytest.raises(tg.UnknownActionError, match="is not an action of task 'card_making'"):
            card_graph.resolve(huge)


def test_an_echoed_line_shows_control_bytes_as_visible_characters_under_their_column(tmp_path):
    """A file's escape sequences, bell, C1 controls and bidi overrides must not reach the terminal."""
    path = tmp_path / "x.aog"
    path.write_bytes('task t "\x1b[2J\x07\x9b31m\u202eok\x7f" foo\naction a\ngoal <- a\n'.encode())
    with pytest.raises(tg.AogSyntaxError) as info:
        tg.load(path)
    head, source, caret, *_ = str(info.value).split("\n")
    assert head.startswith(f"{path}:1:24: error: unexpected 'foo'")
    assert source == '   1 | task t "\u241b[2J\u2407\ufffd31m\ufffdok\u2421" foo'
    assert caret.index("^") == source.index("foo")
    assert tg.errors.printable("a\tb\u00a0c\nd\u2028") == "a\u2409b c\nd\ufffd"
    with pytest.raises(tg.AogValidationError) as info:  # the file's name and a hint are shown alike
        tg.parse("task t\naction a\ngoal <- b\n", "x\x1b[2J.aog")
    assert str(info.value).startswith("x\u241b[2J.aog:3:9: error: unknown name 'b'")
    shown = tg.errors.Diagnostic("f.aog", "bad", 1, 2, 3, source_line="\tfoo", hint="did you mean 'a\x1b[2J'?").render()
    assert "\x1b" not in shown and shown.endswith("hint: did you mean 'a\u241b[2J'?")
    assert "   1 |  foo\n" in shown  # a tab is a column, not a control picture


def test_the_cli_echoes_no_control_byte_of_a_path(tmp_path, capsys):
    from aog.cli import main

    missing = tmp_path / "no\x1b[2J.aog"
    assert main(["check", str(missing)]) == 2
    assert "no\u241b[2J.aog: error: cannot read the file" in capsys.readouterr().err
    assert main(["train", str(missing), "--demos", str(tmp_path), "--out", str(tmp_path / "m.safetensors")]) == 2
    err = capsys.readouterr().err
    assert "\x1b" not in err and "\u241b[2J.aog" in err
