"""The picture of an AND-OR graph: layout invariants, what is drawn, and the files written."""

from __future__ import annotations

import itertools
import random
import subprocess
import sys

import pytest

import taskgraph as tg
from aog.cli import main
from taskgraph.draw import RADIUS, SUFFIXES, _extent, _figure, draw_graph, layout
from taskgraph.model import GOAL, NodeKind

TEA = """
task make_tea "Make a cup of tea"
action take_cup "Take a cup"
action take_teabag "Take a tea bag"
action pour_water "Pour hot water"
action add_milk "Add milk"
action add_lemon "Add lemon"
action stir "Stir"
action take_back "Bring the hand back"
pour_water <- take_cup & take_teabag
stir <- pour_water & (add_milk | add_lemon)
add_milk <- pour_water
add_lemon <- pour_water
subtask prepare "Prepare the cup" <- take_cup & take_teabag
goal <- stir
recur take_back after take_cup, take_teabag
"""


@pytest.fixture
def tea_graph():
    return tg.parse(TEA, "tea.aog")


def random_graph(seed: int) -> tg.AndOrGraph:
    """A random task: preconditions over earlier actions with nested AND/OR, a subtask, a recurring action."""
    rng = random.Random(seed)
    n = rng.randint(3, 9)
    names = [f"a{i}" for i in range(n)]

    def expr(pool, depth):
        if depth == 0 or len(pool) == 1 or rng.random() < 0.4:
            return rng.choice(pool)
        parts = [expr(pool, depth - 1) for _ in range(rng.randint(2, 3))]
        return "(" + rng.choice([" & ", " | "]).join(dict.fromkeys(parts)) + ")"

    lines = ["task rand", *(f"action {a}" for a in names), "action back"]
    lines += [f"{a} <- {expr(names[:i], 2)}" for i, a in enumerate(names) if i and rng.random() < 0.8]
    lines += [f"subtask s <- {expr(names, 1)}", f"goal <- {expr([*names, 's'], 2)}"]
    lines.append(f"recur back after {', '.join(rng.sample(names, rng.randint(1, n)))}")
    return tg.parse("\n".join(lines) + "\n", f"rand{seed}.aog")


def requirements(graph, node):
    """The actions and subtasks that ``node``'s expression names, read through the AND/OR nodes."""
    out, stack = set(), list(graph.graph.predecessors(node))
    while stack:
        m = stack.pop()
        if graph.graph.nodes[m]["kind"] in (NodeKind.AND, NodeKind.OR):
            stack.extend(graph.graph.predecessors(m))
        else:
            out.add(m)
    return out


def graphs(card_graph, tea_graph):
    return [card_graph, tea_graph, *(random_graph(s) for s in range(25))]


def test_layout_places_every_drawn_node_once(card_graph):
    pos = layout(card_graph)
    assert set(pos) == {*card_graph.actions, *card_graph.subtasks, GOAL}
    assert layout(card_graph) == pos  # deterministic


def test_requirements_below_dependents_and_goal_on_top(card_graph, tea_graph):
    for graph in graphs(card_graph, tea_graph):
        pos = layout(graph)
        for v in pos:
            for u in requirements(graph, v):
                assert pos[u][1] < pos[v][1], (graph.source, u, v)
        assert all(y < pos[GOAL][1] for n, (_, y) in pos.items() if n != GOAL)
        for r in graph.recurring:  # drawn apart, below everything else
            assert all(pos[r][1] < y for n, (_, y) in pos.items() if n not in graph.recurring)


def test_layout_leaves_room_for_every_node_and_its_label(card_graph, tea_graph):
    for graph in graphs(card_graph, tea_graph):
        pos = layout(graph)
        for a, b in itertools.combinations(pos, 2):
            (xa, ya), (xb, yb) = pos[a], pos[b]
            assert max(abs(xa - xb), abs(ya - yb)) >= 2 * RADIUS, (graph.source, a, b)
            if ya == yb:  # same row: the extents, labels included, keep apart
                left, right = (a, b) if xa < xb else (b, a)
                assert pos[left][0] + _extent(graph, left)[1] < pos[right][0] - _extent(graph, right)[0]


@pytest.mark.parametrize("which", ["card", "tea"])
def test_drawn_shapes_and_labels_do_not_overlap(which, card_graph, tea_graph):
    graph = card_graph if which == "card" else tea_graph
    fig, artists = _figure(graph)
    renderer = fig.canvas.get_renderer()
    boxes = [(n, a.get_window_extent(renderer)) for n, a in artists if getattr(a, "get_text", lambda: "x")()]
    assert {n for n, _ in boxes} == set(layout(graph))
    for (na, ba), (nb, bb) in itertools.combinations(boxes, 2):
        if na != nb:
            assert not ba.overlaps(bb), (na, nb)


def test_and_arcs_or_markers_and_recurring_curves(card_graph, tea_graph):
    from matplotlib.patches import Arc, PathPatch

    def count(graph, kind):
        return sum(1 for _, d in graph.graph.nodes(data=True) if d["kind"] is kind)

    for graph, ors in ((card_graph, 0), (tea_graph, 1)):
        fig, _ = _figure(graph)
        ax = fig.axes[0]
        assert sum(isinstance(p, Arc) for p in ax.patches) == count(graph, NodeKind.AND)
        assert sum(t.get_text() == "OR" for t in ax.texts) == count(graph, NodeKind.OR) == ors
        dotted = [p for p in ax.patches if isinstance(p, PathPatch) and p.get_linestyle() == ":"]
        assert len(dotted) == len(graph.recur_after)
        dashed = [p for p in ax.patches if isinstance(p, PathPatch) and p.get_linestyle() == "--"]
        assert len(dashed) == 2 * ors  # the two OR alternatives of the tea task


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_writes_each_format(suffix, card_graph, tmp_path):
    out = tmp_path / f"card{suffix}"
    draw_graph(card_graph, out, title="Card")
    data = out.read_bytes()
    if suffix == ".png":
        assert data.startswith(b"\x89PNG\r\n\x1a\n")
    elif suffix == ".pdf":
        assert data.startswith(b"%PDF-")
    else:
        text = data.decode()
        assert "<svg" in text and all(a in text for a in card_graph.actions) and "Card" in text
    assert [p.name for p in tmp_path.iterdir()] == [out.name]  # no temporary file left behind


def test_or_graph_draws(tea_graph, tmp_path):
    draw_graph(tea_graph, tmp_path / "TEA.PNG")
    assert (tmp_path / "TEA.PNG").read_bytes().startswith(b"\x89PNG")


def test_draw_graph_refuses_other_suffixes(card_graph, tmp_path):
    with pytest.raises(tg.TaskGraphError, match=r"x\.jpg: error: the picture must end in one of \.png, \.svg, \.pdf"):
        draw_graph(card_graph, tmp_path / "x.jpg")
    assert not list(tmp_path.iterdir())


def test_cli_draw_refuses_a_bad_suffix(card_graph, tmp_path, capsys):
    out = tmp_path / "x.txt"
    assert main(["draw", card_graph.source, "-o", str(out)]) == 2
    assert "x.txt: error: the picture must end in one of .png, .svg, .pdf" in capsys.readouterr().err
    assert not out.exists()


def test_cli_draw_writes_a_png(card_graph, tmp_path, capsys):
    out = tmp_path / "card.png"
    assert main(["draw", card_graph.source, "-o", str(out)]) == 0
    assert out.read_bytes().startswith(b"\x89PNG") and f"wrote {out}" in capsys.readouterr().out


def test_importing_draw_does_not_import_matplotlib():
    code = "import sys, taskgraph.draw; sys.exit('matplotlib' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_characters_the_font_lacks_give_one_plain_warning(tmp_path, capsys, recwarn):
    graph = tg.parse('task t "private \ue000\ue001"\naction a "\ue002"\ngoal <- a\n')  # private use: no font has them
    draw_graph(graph, tmp_path / "g.png")
    err = capsys.readouterr().err
    assert err.count("warning: the font lacks some characters") == 1
    assert not [w for w in recwarn if "missing from font" in str(w.message)]


def test_a_huge_name_or_description_does_not_make_a_huge_picture():
    def extent(name, text):
        graph = tg.parse(f'task t\naction {name} "{text}"\ngoal <- {name}\n')
        return _extent(graph, name)

    normal = extent("a" * 36, "b " * 40)  # both at the caps: 36 characters of name, 4 lines
    left, right, half = extent("a" * 5000, "b " * 2000)
    assert right - left <= normal[1] - normal[0] + 1e-9 and half <= normal[2] + 1e-9


def test_dot_escapes_quotes_and_backslashes_in_free_text():
    import re

    g = tg.parse('task t "A \\"quoted\\" task"\naction a "say \\"hi\\""\n'
                 'subtask s "Say \\"hi\\" \\\\ there" <- a\ngoal <- s\n')
    assert g.node("s").description == 'Say "hi" \\ there'
    dot = tg.to_dot(g)
    quoted = re.compile(r'"(?:[^"\\]|\\.)*"')  # a DOT string: escaped quotes and backslashes inside
    for line in dot.splitlines():
        assert '"' not in quoted.sub("", line), line  # every quote opens or closes a whole string
    labels = [m[1:-1] for m in quoted.findall(dot)]
    decoded = [re.sub(r"\\(.)", r"\1", x) for x in labels]
    assert 'Say "hi" \\ there' in decoded


def plain_order(start, down, up, labels):
    """The barycentre sweeps of draw._order, counting every crossing and inversion afresh each time."""
    from taskgraph.draw import _crossings, _sweeps

    def key(rows):
        ranks = [[labels[n] for n in row if n in labels] for row in rows]
        return _crossings(rows, down), sum(a > b for r in ranks for i, a in enumerate(r) for b in r[i + 1:])

    rng, best, best_key = random.Random(0), start, (float("inf"), float("inf"))
    for attempt in range(8):
        rows = [rng.sample(r, len(r)) if attempt else list(r) for r in start]
        for sweep, k, nbr in _sweeps(rows, down, up, 12):
            index = {n: i for i, n in enumerate(rows[k - 1] if sweep % 2 == 0 else rows[k + 1])}
            old = {n: i for i, n in enumerate(rows[k])}
            rows[k].sort(key=lambda n: sum(index[m] for m in nbr[n]) / len(nbr[n]) if nbr[n] else old[n])
            for cand in (rows, [r[::-1] for r in rows]):
                if key(cand) < best_key:
                    best, best_key = [list(r) for r in cand], key(cand)
    return best


def test_the_sweeps_keep_the_order_a_full_recount_finds(card_graph, tea_graph, monkeypatch):
    """draw._swept recounts only the row a sweep changed: it must pick the order that a full
    recount of every candidate picks."""
    from taskgraph import draw

    chain = tg.parse("task c\n" + "".join(f"action a{i}\n" for i in range(12))
                     + "".join(f"a{i} <- a{i - 1} & a{i // 2}\n" for i in range(1, 12)) + "goal <- a11\n")
    for graph in [*graphs(card_graph, tea_graph), chain]:
        calls = []
        monkeypatch.setattr(draw, "_order", lambda *a, _f=draw._order, _calls=calls: _calls.append(a) or _f(*a))
        draw.layout(graph)
        monkeypatch.undo()
        (start, down, up, labels), = calls
        assert draw._swept(start, down, up, labels) == plain_order(start, down, up, labels), graph.name
