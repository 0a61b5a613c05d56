"""A matplotlib picture of an AND-OR graph, in the style of the paper's figure.

Actions are circles with their label inside and their name and description beside;
subtasks and the goal are boxes. Requirements sit below their dependents, on layers given
by the longest path from the sources and ordered by barycentre sweeps to reduce crossings;
edges that span layers bend through placeholder points. An AND joins its edges in a dot
below the dependent with an arc across them; an OR joins dashed edges in a hollow dot
marked "OR". Recurring actions sit on a row of their own below everything, tied to their
triggers by dotted curves. Coordinates are inches. matplotlib is imported inside the
functions, so ``import taskgraph`` stays fast.
"""

from __future__ import annotations

import itertools
import math
import os
import random
import sys
import textwrap
import warnings
from pathlib import Path

import networkx as nx

from .atomic import atomic_path
from .errors import TaskGraphError
from .model import GOAL, AndOrGraph, NodeKind

__all__ = ["SUFFIXES", "draw_graph", "layout"]

SUFFIXES = (".png", ".svg", ".pdf")

RADIUS = 0.22  # action circle radius
GAP = 1.3  # vertical distance between layers
FONT = 7.5  # points
CHAR_W = 0.62 * FONT / 72  # a generous width of one character of bold DejaVu Sans
LINE_H = 1.3 * FONT / 72
WRAP = 18  # characters per line of a label
MAX_LINES = 4  # lines of a description or caption, the last one shortened with "[...]"
SEP = 0.25  # free space between neighbours on a layer
PALETTE = ("#eeac6e", "#f7d86c", "#b8d8b1", "#a9c9ea", "#d7b2dd", "#f2b0b0", "#c9c19d")
INTERNAL = (NodeKind.AND, NodeKind.OR)


def _kind(graph, n):
    return graph.graph.nodes[n]["kind"] if isinstance(n, str) else None  # placeholders are tuples


def _lines(graph, n) -> list[str]:
    """An action's name then its wrapped description; a box's wrapped caption."""
    node = graph.node(n)
    if node.kind is NodeKind.ACTION:
        name = n if len(n) <= 2 * WRAP else n[: 2 * WRAP - 3] + "..."  # textwrap cannot break a name
        return [name, *textwrap.wrap(node.description, WRAP, max_lines=MAX_LINES)]
    if node.kind is NodeKind.GOAL:
        return textwrap.wrap(f"Goal: {graph.description or graph.name}", WRAP, max_lines=MAX_LINES)
    return textwrap.wrap(node.description or n, WRAP, max_lines=MAX_LINES)


def _extent(graph, n) -> tuple[float, float, float]:
    """(left, right, half height) of a node around its centre, its label included."""
    kind = _kind(graph, n)
    if kind is None:
        return 0.1, 0.1, 0.0
    lines = _lines(graph, n)
    width = max(map(len, lines)) * CHAR_W
    if kind is NodeKind.ACTION:
        return RADIUS, (RADIUS if graph.node(n).recurring else RADIUS + 0.07 + width), RADIUS
    return width / 2 + 0.1, width / 2 + 0.1, len(lines) * LINE_H / 2 + 0.08


def _leaves(graph, n) -> list[str]:
    """The drawn nodes that ``n``'s requirement names, looking through AND/OR nodes."""
    out, stack = set(), list(graph.graph.predecessors(n))
    while stack:
        m = stack.pop()
        if _kind(graph, m) in INTERNAL:
            stack.extend(graph.graph.predecessors(m))
        else:
            out.add(m)
    return sorted(out)


def _gap(rows, down, k) -> int:
    """Edge crossings between rows ``k - 1`` and ``k``."""
    at = {n: i for i, n in enumerate(rows[k - 1])}
    edges = [(i, at[d]) for i, n in enumerate(rows[k]) for d in down[n]]
    return sum(1 for a, b in edges for c, d in edges if a < c and b > d)


def _crossings(rows, down, around=None) -> int:
    """Edge crossings between neighbouring rows (only those touching row ``around`` if given)."""
    gaps = range(1, len(rows)) if around is None else (around, around + 1)
    return sum(_gap(rows, down, k) for k in gaps if 0 < k < len(rows))


def _sweeps(rows, down, up, count):
    """Rows to revisit, alternately bottom-up (against ``down``) and top-down (against ``up``)."""
    for sweep in range(count):
        for k in range(1, len(rows)) if sweep % 2 == 0 else range(len(rows) - 2, -1, -1):
            yield sweep, k, down if sweep % 2 == 0 else up


def _inversions(row, labels) -> int:
    ranks = [labels[n] for n in row if n in labels]
    return sum(a > b for i, a in enumerate(ranks) for b in ranks[i + 1:])


def _swept(start, down, up, labels):
    """The best order that barycentre sweeps from a few starting orders reach.

    Fewest crossings win; ties go to the order closest to label order (fewest inversions).
    """
    # A sweep changes one row at a time, so the crossings and inversions are kept per gap and
    # per row and only those of the changed row recounted (a 120-layer chain: 0.3 s, not 13 s).
    # Mirroring every row keeps the crossings and turns each row's inversions into the rest of
    # its pairs (labels are unique).
    pairs = sum(m * (m - 1) // 2 for m in (sum(n in labels for n in r) for r in start))
    rng, best, best_key = random.Random(0), start, (math.inf, math.inf)
    for attempt in range(8):  # the first attempt starts from label order, the others shuffled
        rows = [rng.sample(r, len(r)) if attempt else list(r) for r in start]
        gaps = [0] + [_gap(rows, down, k) for k in range(1, len(rows))]
        inv = [_inversions(r, labels) for r in rows]
        for sweep, k, nbr in _sweeps(rows, down, up, 12):
            index = {n: i for i, n in enumerate(rows[k - 1] if sweep % 2 == 0 else rows[k + 1])}
            old = {n: i for i, n in enumerate(rows[k])}
            rows[k].sort(key=lambda n: sum(index[m] for m in nbr[n]) / len(nbr[n]) if nbr[n] else old[n])
            for j in (k, k + 1):
                if 0 < j < len(rows):
                    gaps[j] = _gap(rows, down, j)
            inv[k] = _inversions(rows[k], labels)
            crossings, inverted = sum(gaps), sum(inv)
            for mirror, c in ((False, (crossings, inverted)), (True, (crossings, pairs - inverted))):
                if c < best_key:
                    best, best_key = [r[::-1] if mirror else list(r) for r in rows], c
    return best


def _order(start, down, up, labels):
    """:func:`_swept`, then neighbour swaps that take out crossings (or inversions) one row at a time."""
    def key(rows, k):
        return _crossings(rows, down, k), _inversions(rows[k], labels)

    best = _swept(start, down, up, labels)
    for _, k in itertools.product(range(2), range(len(best))):  # then two passes of neighbour swaps
        for i in range(len(best[k]) - 1):
            before, row = key(best, k), best[k]
            row[i], row[i + 1] = row[i + 1], row[i]
            if key(best, k) >= before:
                row[i], row[i + 1] = row[i + 1], row[i]
    return best


def _pack(row, want, x, ext) -> None:
    """Place ``row`` left to right as near ``want`` as the spacing allows, centred on it."""
    if not row:
        return
    gaps = [ext[a][1] + SEP + ext[b][0] for a, b in itertools.pairwise(row)]
    xs = [want[row[0]]]
    for gap, n in zip(gaps, row[1:]):
        xs.append(max(want[n], xs[-1] + gap))
    for i in range(len(row) - 2, -1, -1):
        xs[i] = min(xs[i], xs[i + 1] - gaps[i])
    shift = sum(want[n] - xi for n, xi in zip(row, xs)) / len(row)
    x.update({n: xi + shift for n, xi in zip(row, xs)})


def _plan(graph: AndOrGraph):
    """Positions of drawn nodes and placeholders, the placeholder chain of each edge, and extents."""
    g = graph.graph
    drawn = [n for n in nx.topological_sort(g) if _kind(graph, n) not in INTERNAL and not g.nodes[n].get("recurring")]
    reqs = {n: _leaves(graph, n) for n in drawn}
    layer: dict = {}
    for n in drawn:  # longest path from the sources
        layer[n] = 1 + max((layer[u] for u in reqs[n]), default=-1)
    if len(layer) > 1:  # the goal alone on top
        layer[GOAL] = max(layer[GOAL], 1 + max(v for k, v in layer.items() if k != GOAL))
    down, up, chains = {n: [] for n in drawn}, {n: [] for n in drawn}, {}
    for v in drawn:
        for u in reqs[v]:
            chains[u, v] = [("~", u, v, k) for k in range(layer[u] + 1, layer[v])]
            for d in chains[u, v]:
                layer[d], down[d], up[d] = d[3], [], []
            for a, b in itertools.pairwise([u, *chains[u, v], v]):
                down[b].append(a)
                up[a].append(b)
    order = sorted(layer, key=lambda n: graph.labels.get(n, -1))
    rows = _order([[n for n in order if layer[n] == k] for k in range(max(layer.values()) + 1)], down, up, graph.labels)
    ext, x = {n: _extent(graph, n) for n in [*layer, *graph.recurring]}, {}
    for row in rows:
        _pack(row, dict.fromkeys(row, 0.0), x, ext)
    for sweep, k, nbr in _sweeps(rows, down, up, 16):  # pull nodes towards their neighbours, both sides at the end
        near = {n: nbr[n] + (down[n] + up[n] if sweep >= 8 else []) for n in rows[k]}
        _pack(rows[k], {n: sum(x[m] for m in near[n]) / len(near[n]) if near[n] else x[n] for n in rows[k]}, x, ext)
    triggers = {r: [x[t] for t in graph.node(r).triggers if t in x] or [0.0] for r in graph.recurring}
    want = {r: sum(xs) / len(xs) for r, xs in triggers.items()}
    _pack(sorted(want, key=want.get), want, x, ext)
    pos = {n: (x[n], layer[n] * GAP) for n in layer}
    pos.update({r: (x[r], -1.2 * GAP) for r in graph.recurring})
    return pos, chains, ext


def layout(graph: AndOrGraph) -> dict[str, tuple[float, float]]:
    """Centre ``(x, y)`` in inches of every action, subtask and the goal; y grows upward."""
    pos, _, _ = _plan(graph)
    return {n: p for n, p in pos.items() if isinstance(n, str)}


def _smooth(points):
    """A path through ``points``: straight ends, quadratic bends at the inner points."""
    from matplotlib.path import Path as MplPath

    mids = [((a[0] + b[0]) / 2, (a[1] + b[1]) / 2) for a, b in itertools.pairwise(points)]
    verts, codes = [points[0], mids[0]], [MplPath.MOVETO, MplPath.LINETO]
    for p, m in zip(points[1:-1], mids[1:]):
        verts += [p, m]
        codes += [MplPath.CURVE3, MplPath.CURVE3]
    return MplPath([*verts, points[-1]], [*codes, MplPath.LINETO])


def _figure(graph: AndOrGraph, title: str | None = None):
    """The figure, and ``(node id, artist)`` for every node shape and label (for the tests)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Arc, Circle, FancyArrowPatch, FancyBboxPatch, PathPatch
    from matplotlib.path import Path as MplPath

    g, (pos, chains, ext) = graph.graph, _plan(graph)
    colour: dict = {}
    for i, s in enumerate(graph.subtasks):  # an action takes the colour of the first subtask needing it
        for a in [s, *sorted(nx.ancestors(g, s))]:
            colour.setdefault(a, PALETTE[i % len(PALETTE)])
    fig = plt.figure()
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    artists, line = [], {"color": "#333333", "lw": 1.0, "zorder": 1}

    def text(v, *args, **kw):
        artists.append((v, ax.text(*args, fontsize=FONT, parse_math=False, zorder=5, **kw)))

    def top(u):  # edges leave a requirement at its top, clear of its label
        return pos[u][0], pos[u][1] + ext[u][2]

    def arrow(points, v):  # ends on the boundary of v's circle or box
        (cx, cy), (_, half_w, half_h), (px, py) = pos[v], ext[v], points[-2]
        dx, dy = px - cx, py - cy
        t = RADIUS / math.hypot(dx, dy) if _kind(graph, v) is NodeKind.ACTION else \
            min(half_w / abs(dx) if dx else math.inf, half_h / abs(dy) if dy else math.inf)
        path = _smooth([*points[:-1], (cx + t * dx, cy + t * dy)])
        ax.add_patch(FancyArrowPatch(path=path, arrowstyle="-|>", mutation_scale=9, **line))

    def junction(node, v, at, depth):  # an AND/OR node at ``at``, with its inputs below it
        is_or, angles, spot = g.nodes[node]["kind"] is NodeKind.OR, [], {}
        inner = {p: [pos[[c, *chains[c, v]][-1]][0] for c in _leaves(graph, p)] for p in g.predecessors(node)
                 if _kind(graph, p) in INTERNAL}  # a nested AND/OR goes above its inputs, apart from its siblings
        want = {p: sum(xs) / len(xs) for p, xs in inner.items()}
        _pack(sorted(want, key=want.get), want, spot, dict.fromkeys(want, (0.2, 0.2)))
        for p in sorted(g.predecessors(node)):
            if p in spot:
                pts = [(spot[p], at[1] - 0.45 * 0.5**depth), at]
                junction(p, v, pts[0], depth + 1)
            else:
                pts = [top(p), *(pos[q] for q in chains[p, v]), at]
            ax.add_patch(PathPatch(_smooth(pts), fill=False, linestyle="--" if is_or else "-", **line))
            angles.append(math.degrees(math.atan2(pts[-2][1] - at[1], pts[-2][0] - at[0])))
        ax.add_patch(Circle(at, 0.045, facecolor="white" if is_or else "#222222", edgecolor="#222222", zorder=4))
        if is_or:
            ax.text(at[0] + 0.08, at[1], "OR", fontsize=FONT - 1.5, va="center", color="#444444")
        else:
            ax.add_patch(Arc(at, 0.36, 0.36, theta1=min(angles), theta2=max(angles), lw=0.9, color="#333333"))

    for v, (vx, vy) in pos.items():
        kind, req = _kind(graph, v), next(iter(g.predecessors(v)), None) if isinstance(v, str) else None
        if kind is None:
            continue
        if req is not None and _kind(graph, req) in INTERNAL:
            at = (vx, vy - ext[v][2] - 0.3)
            junction(req, v, at, 1)
            arrow([at, (vx, vy)], v)
        elif req is not None:
            arrow([top(req), *(pos[q] for q in chains[req, v]), (vx, vy)], v)
        name, *rest = lines = _lines(graph, v)
        if kind is NodeKind.ACTION:
            recurring = g.nodes[v]["recurring"]
            shape = Circle((vx, vy), RADIUS, facecolor="#f2f2f2" if recurring else colour.get(v, "#e4e4e4"),
                           edgecolor="#555555", lw=0.8, linestyle="--" if recurring else "-", zorder=3)
            ax.text(vx, vy, str(g.nodes[v]["label"]), ha="center", va="center", fontsize=FONT + 2, fontweight="bold",
                    zorder=5)
            if recurring:  # label below: the dotted curves come in from above
                text(v, vx, vy - RADIUS - 0.04, name, ha="center", va="top", fontweight="bold")
                text(v, vx, vy - RADIUS - 0.06 - LINE_H, "\n".join(rest), ha="center", va="top", linespacing=1.1)
            else:
                text(v, vx + RADIUS + 0.07, vy + (0.01 if rest else 0), name, va="bottom" if rest else "center",
                     fontweight="bold")
                text(v, vx + RADIUS + 0.07, vy - 0.01, "\n".join(rest), va="top", linespacing=1.1)
            for t in g.nodes[v]["triggers"]:  # a dotted curve leaving the trigger downward
                (tx, ty), mid = pos[t], (vy + pos[t][1]) / 2
                curve = MplPath([(tx, ty), (tx, mid), (vx, mid), (vx, vy)], [MplPath.MOVETO] + [MplPath.CURVE4] * 3)
                ax.add_patch(PathPatch(curve, fill=False, linestyle=":", lw=1.1, color="#777777", zorder=1))
        else:
            left, right, half_h = ext[v]
            shape = FancyBboxPatch((vx - left, vy - half_h), left + right, 2 * half_h, lw=0.8, zorder=3,
                                   boxstyle="round,pad=0,rounding_size=0.06", edgecolor="#555555",
                                   facecolor="#e9c3c6" if kind is NodeKind.GOAL else colour.get(v, "#e4e4e4"))
            text(v, vx, vy, "\n".join(lines), ha="center", va="center", fontweight="bold", linespacing=1.1)
        ax.add_patch(shape)
        artists.append((v, shape))
    xs = [p[0] + s * ext[n][i] for n, p in pos.items() for s, i in ((-1, 0), (1, 1))]
    ys = [p[1] - ext[n][2] for n, p in pos.items()]
    pad = max(0.3, (4.6 - max(xs) + min(xs)) / 2)  # at least as wide as the key at the bottom
    x0, x1, y0, y1 = min(xs) - pad, max(xs) + pad, min(ys) - 0.95, max(ys) + 2 * RADIUS + 0.6
    fig.set_size_inches(x1 - x0, y1 - y0)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    heading = title if title is not None else f"{graph.name}: {graph.description}" if graph.description else graph.name
    ax.text((x0 + x1) / 2, y1 - 0.2, heading, ha="center", va="top", fontsize=FONT + 3, fontweight="bold",
            parse_math=False)
    ax.text(x0 + 0.15, y0 + 0.12, "arc: AND (all needed)    dashed + OR: any one    dotted: recurs after",
            fontsize=FONT - 1, color="#555555", va="bottom")
    return fig, artists


def draw_graph(graph: AndOrGraph, path: str | os.PathLike, title: str | None = None) -> None:
    """Write a picture of ``graph`` to ``path`` atomically; the suffix (.png, .svg, .pdf) picks the format."""
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIXES:
        raise TaskGraphError(f"{path}: error: the picture must end in one of {', '.join(SUFFIXES)}")
    import matplotlib
    import matplotlib.pyplot as plt

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        fig, _ = _figure(graph, title)
        try:  # SVG keeps its text as text, so it stays searchable and small
            with atomic_path(path) as tmp, matplotlib.rc_context({"svg.fonttype": "none"}):
                fig.savefig(tmp, format=suffix[1:], dpi=150)
        finally:
            plt.close(fig)
    glyphs = [w for w in caught if "missing from font" in str(w.message)]
    for w in caught:
        if w not in glyphs:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    if glyphs:  # one plain line, not matplotlib's one per character
        print(f"{path}: warning: the font lacks some characters of the task's names or texts; they show as boxes",
              file=sys.stderr)
