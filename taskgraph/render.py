"""An :class:`AndOrGraph` as text: canonical ``.aog`` source and Graphviz DOT.

The matplotlib picture is in :mod:`taskgraph.draw`, so that this module stays free of
plotting imports.
"""

from __future__ import annotations

from .model import GOAL, AndOrGraph, NodeKind

__all__ = ["to_aog", "to_dot", "expression_text"]


def _quote(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _terms(graph: AndOrGraph, node_id: str):
    """The expression at ``node_id`` in canonical form: a name, or ``(op, operands)`` with ``op`` "&" or "|"
    and ``operands`` its distinct operands, an operand of the same operator merged into it, as the parser
    does (``a & (b & c)`` is ``a & b & c``). A repeated operand collapses (``a | a`` is ``a``) first, so
    ``c & (b & d | d & b)`` is ``b & c & d``, and the text is a fixed point of parse and render."""
    kind = graph.graph.nodes[node_id]["kind"]
    if kind in (NodeKind.ACTION, NodeKind.SUBTASK):
        return node_id
    op = "&" if kind is NodeKind.AND else "|"
    operands = set()
    for p in graph.graph.predecessors(node_id):
        term = _terms(graph, p)
        operands |= set(term[1]) if isinstance(term, tuple) and term[0] == op else {term}
    if len(operands) == 1:
        return operands.pop()
    return op, frozenset(operands)


def _text(term, inside_and: bool = False) -> str:
    if not isinstance(term, tuple):
        return term
    op, operands = term
    text = f" {op} ".join(sorted(_text(t, inside_and=op == "&") for t in operands))  # sorted: canonical
    return f"({text})" if inside_and and op == "|" else text


def expression_text(graph: AndOrGraph, node_id: str) -> str:
    """Render the expression rooted at ``node_id`` in canonical form (see :func:`_terms`), operands sorted."""
    return _text(_terms(graph, node_id))


def to_aog(graph: AndOrGraph, *, triggers_as_declared: bool = False) -> str:
    """Canonical ``.aog`` text: explicit labels, a fixed statement order, no comments.

    ``parse(to_aog(g))`` gives a graph equal to ``g``; two sources that differ only in
    comments, layout, statement order or operand order give the same text.
    ``triggers_as_declared`` writes each ``recur`` statement's triggers in the source's order, as
    the canonical text did before they were sorted by label (the hash of old datasets and models).
    """
    head = f"task {graph.name}" + (f" {_quote(graph.description)}" if graph.description else "")
    lines = [head]
    for a in graph.actions:
        node = graph.node(a)
        lines.append(f"action {a} = {node.label}" + (f" {_quote(node.description)}" if node.description else ""))
    for a in graph.actions:
        req = graph.requirement(a)
        if req is not None:
            lines.append(f"{a} <- {expression_text(graph, req)}")
    for s in sorted(graph.subtasks):
        node = graph.node(s)
        desc = f" {_quote(node.description)}" if node.description else ""
        lines.append(f"subtask {s}{desc} <- {expression_text(graph, graph.requirement(s))}")
    lines.append(f"goal <- {expression_text(graph, graph.requirement(GOAL))}")
    for r in graph.recurring:
        triggers = graph.node(r).triggers
        if not triggers_as_declared:
            triggers = sorted(triggers, key=graph.labels.__getitem__)  # their order has no meaning
        lines.append(f"recur {r} after {', '.join(triggers)}")
    return "\n".join(lines) + "\n"


def to_dot(graph: AndOrGraph) -> str:
    """Graphviz text: actions as circles, subtasks and the goal as boxes, AND/OR as small nodes."""

    def text(value: str) -> str:
        """Free text for a quoted DOT string: its backslashes and quotes escaped."""
        return value.replace("\\", "\\\\").replace('"', '\\"')

    def dot_id(node_id: str) -> str:
        return '"' + text(node_id) + '"'

    out = [f"digraph {dot_id(graph.name)} {{", "  rankdir=BT;", '  node [fontname="Helvetica"];']
    for node_id, data in graph.graph.nodes(data=True):
        kind = data["kind"]
        if kind is NodeKind.ACTION:
            label = f"{data['label']}\\n{node_id}"
            style = ', style=dashed' if data.get("recurring") else ""
            out.append(f"  {dot_id(node_id)} [shape=circle, label=\"{label}\"{style}];")
        elif kind is NodeKind.SUBTASK:
            out.append(f"  {dot_id(node_id)} [shape=box, label=\"{text(data.get('description') or node_id)}\"];")
        elif kind is NodeKind.GOAL:
            out.append(f"  {dot_id(node_id)} [shape=box, style=bold, label=\"goal: {text(graph.name)}\"];")
        elif kind is NodeKind.AND:
            out.append(f"  {dot_id(node_id)} [shape=point, width=0.12, xlabel=\"AND\"];")
        else:
            out.append(f"  {dot_id(node_id)} [shape=diamond, width=0.25, height=0.25, label=\"OR\", fontsize=8];")
    for u, v in graph.graph.edges:
        style = " [style=dashed, color=gray40]" if graph.graph.nodes[v]["kind"] is NodeKind.OR else ""
        out.append(f"  {dot_id(u)} -> {dot_id(v)}{style};")
    for r in graph.recurring:
        for t in graph.node(r).triggers:
            out.append(f"  {dot_id(t)} -> {dot_id(r)} [style=dotted, arrowhead=none, constraint=false];")
    out.append("}")
    return "\n".join(out) + "\n"
