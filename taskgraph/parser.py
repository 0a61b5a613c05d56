"""Parse ``.aog`` text into an :class:`AndOrGraph` (lark LALR, positions on)."""

from __future__ import annotations

import codecs
import difflib
import os
from dataclasses import dataclass, field
from functools import lru_cache
from importlib.resources import files

import lark
import networkx as nx
from lark import Lark, Token, Transformer

from .errors import AogSyntaxError, AogValidationError, Diagnostic, TaskGraphError
from .model import GOAL, MAX_DEPTH, AndOrGraph, ExpressionTooDeepError, NodeKind

__all__ = ["parse", "load", "KEYWORDS", "MAX_LABEL", "MAX_NESTING"]

KEYWORDS = frozenset({"task", "action", "subtask", "goal", "recur", "after"})
#: Deepest nesting of ``&``/``|`` groups accepted; deeper input is refused, not recursed into.
MAX_NESTING = 64
MAX_LABEL = 2**31 - 1  #: the largest label an action may bind
MAX_SUGGESTIONS = 20  #: unknown names given a "did you mean" hint, per file
MAX_FILE_BYTES = 16 * 2**20  #: the largest .aog file read (a task of thousands of actions is well under 1 MiB)

# Known-bad snippets: lark matches the failing parser state against these to name the mistake.
_SYNTAX_EXAMPLES = {
    "missing ')'": [
        "task t a <- (b",
        "task t a <- (b & c",
        "task t a <- (b | c",
        "task t a <- (b action c",
        "task t a <- (b & c action d",
        "task t a <- ((b) | c action d",
    ],
    "trailing comma in the trigger list": [
        "task t recur a after b,",
        "task t recur a after b, action c",
        "task t recur a after b, c,",
        "task t recur a after b, c, action d",
    ],
    "an operator needs a name or '(' after it": [
        "task t a <- b &",
        "task t a <- b |",
        "task t a <- b & action c",
        "task t a <- b | action c",
        "task t a <- b & )",
    ],
    "an expression is missing after '<-'": ["task t a <-", "task t a <- action b", "task t a <- )"],
    "a name must be followed by '<-' to state its precondition": [
        "task t a",
        "task t a b",
        "task t a action b",
        "task t a & b",
    ],
    "'=' needs an integer label": ['task t action a = "x"', "task t action a =", "task t action a = b"],
    "'recur' needs 'after' and the trigger actions": ["task t recur a", "task t recur a b", "task t recur a after"],
}

_TERMINAL_TEXT = {"NAME": "a name", "STRING": "a string", "INT": "an integer", "$END": "the end of the file"}


@lru_cache(maxsize=1)
def _parser() -> Lark:
    grammar = files("taskgraph").joinpath("grammar.lark").read_text(encoding="utf-8")
    # The transformer runs inside the LALR parser as rules reduce, so no step recurses over the
    # tree: deeply nested input costs stack-free list operations only.
    # The basic lexer makes a keyword a keyword everywhere, so `action task` fails at `task`
    # instead of silently taking it as a name.
    return Lark(grammar, parser="lalr", lexer="basic", propagate_positions=True, maybe_placeholders=True,
                transformer=_Records())


# --- the parse tree as plain records --------------------------------------------------------


@dataclass
class _Expr:
    """``op`` is "ref" (``token`` set), "and" or "or" (``children`` set)."""

    op: str
    token: Token | None = None
    children: list["_Expr"] = field(default_factory=list)
    depth: int = 0

    def first_token(self) -> Token:
        node = self
        while node.token is None:
            node = node.children[0]
        return node.token

    def refs(self):
        stack = [self]
        while stack:
            node = stack.pop()
            if node.op == "ref":
                yield node.token
            else:
                stack.extend(reversed(node.children))


@dataclass
class _Stmt:
    kind: str
    name: Token | None
    label: Token | None = None
    text: Token | None = None
    expr: _Expr | None = None
    triggers: list[Token] = field(default_factory=list)
    keyword: Token | None = None


class _Records(Transformer):
    """Turn lark's tree into statement records; expressions keep their tokens for positions."""

    def start(self, items):
        return list(items)

    def task_stmt(self, items):
        name, text = items
        return _Stmt("task", name, text=text)

    def action_stmt(self, items):
        name, label, text = items
        return _Stmt("action", name, label=label, text=text)

    def precondition_stmt(self, items):
        name, expr = items
        return _Stmt("precondition", name, expr=expr)

    def subtask_stmt(self, items):
        name, text, expr = items
        return _Stmt("subtask", name, text=text, expr=expr)

    def goal_stmt(self, items):
        keyword, expr = items
        return _Stmt("goal", None, expr=expr, keyword=keyword)

    def recur_stmt(self, items):
        name, *triggers = items
        return _Stmt("recur", name, triggers=list(triggers))

    def ref(self, items):
        return _Expr("ref", token=items[0])

    def _group(self, op, items):
        if len(items) == 1:
            return items[0]
        flat: list[_Expr] = []
        for item in items:  # a & (b & c) is a & b & c: one node, not two
            flat.extend(item.children if item.op == op else [item])
        return _Expr(op, children=flat, depth=1 + max(c.depth for c in flat))

    def and_expr(self, items):
        return self._group("and", items)

    def or_expr(self, items):
        return self._group("or", items)


# --- diagnostics ---------------------------------------------------------------------------------


class _Reporter:
    def __init__(self, filename: str, text: str):
        self.filename = filename
        self.lines = text.split("\n")  # as lark counts lines: a form feed or U+2028 does not end one
        self.errors: list[Diagnostic] = []
        self.warnings: list[Diagnostic] = []

    def _line(self, line: int) -> str:
        return self.lines[line - 1] if 0 < line <= len(self.lines) else ""

    def at(self, line, column, width, message, hint=None, severity="error", expected=()):
        diag = Diagnostic(
            self.filename,
            message,
            line=line,
            column=column,
            end_column=column + max(width, 1),
            source_line=self._line(line),
            hint=hint,
            severity=severity,
            expected=tuple(expected),
        )
        (self.errors if severity == "error" else self.warnings).append(diag)

    def token(self, tok: Token, message, hint=None, severity="error"):
        self.at(tok.line, tok.column, len(tok.value), message, hint, severity)


def _readable(terminal: str) -> str:
    if terminal in _TERMINAL_TEXT:
        return _TERMINAL_TEXT[terminal]
    try:
        pattern = _parser().get_terminal(terminal).pattern
    except KeyError:
        return terminal
    return f"'{pattern.value}'"


def _stray_name(text: str, tok: Token) -> Token | None:
    """The name before ``tok`` when it ends an earlier line: the parser took it for the start of a
    precondition, and ``tok`` (the next line's first token) for the missing '<-'."""
    before = None
    for t in _parser().lex(text):
        if t.start_pos >= tok.start_pos:
            break
        before = t
    return before if before is not None and before.type == "NAME" and before.line < tok.line else None


def _syntax_error(exc: lark.exceptions.UnexpectedInput, text: str, rep: _Reporter) -> AogSyntaxError:
    label, hint_text = None, None
    try:
        label = exc.match_examples(_parser().parse, _SYNTAX_EXAMPLES, use_accepts=True)
    except Exception:  # the table is a hint only; never let it hide the real error
        label = None
    if isinstance(exc, lark.exceptions.UnexpectedCharacters):
        char = text[exc.pos_in_stream]
        found = f"unexpected character {char!r}"
        if char == '"':
            label = "unterminated string (a string must close on its own line)"
        expected = []  # the basic lexer would list every terminal: not a useful hint
        line, column, width = exc.line, exc.column, 1
    else:
        tok = exc.token
        expected = sorted({_readable(t) for t in exc.expected})
        if tok.type == "$END":
            found = "unexpected end of file"
            if tok.end_line is not None:  # lark places the end right after the last token read
                line, column, width = tok.end_line, tok.end_column, 1
            else:
                line, column, width = text.count("\n") + 1, len(text) - (text.rfind("\n") + 1) + 1, 1
        else:
            found = f"unexpected {tok.value!r}"
            line, column, width = tok.line, tok.column, len(tok.value)
            if tok.value in KEYWORDS and "a name" in expected and label is None:
                label, found = f"'{tok.value}' is a keyword and cannot be used as a name", ""
            stray = _stray_name(text, tok) if expected == ["'<-'"] else None
            if stray is not None:  # e.g. 'action a = 0x10' or 'recur r after a b': the name is the mistake
                label, found = None, f"unexpected {stray.value!r}"
                line, column, width = stray.line, stray.column, len(stray.value)
                expected = []
                hint_text = (f"{stray.value!r} ends line {stray.line} but starts no statement: a label is decimal "
                             "digits, triggers are separated by ','; a precondition is NAME <- EXPR")
    message = f"{label}: {found}" if label and found else label or found
    if hint_text is not None:
        hint = hint_text
    elif expected:
        hint = f"expected {', '.join(expected)}"
    else:
        hint = "a name is [A-Za-z_][A-Za-z0-9_]*, a string is double-quoted, '#' starts a comment"
    rep.at(line, column, width, message, hint=hint, expected=expected)
    return AogSyntaxError(rep.errors)


# --- semantic checks and graph building ---------------------------------------------------------


def _unescape(tok: Token | None, rep: _Reporter) -> str:
    if tok is None:
        return ""
    body, out, i = tok.value[1:-1], [], 0
    while i < len(body):
        ch = body[i]
        if ch == "\\":
            nxt = body[i + 1]
            if nxt not in '"\\':
                rep.at(tok.line, tok.column + 1 + i, 2, f"unknown escape '\\{nxt}' in a string",
                       hint='only \\" and \\\\ are escapes')
            out.append(nxt)
            i += 2
        else:
            out.append(ch)
            i += 1
    return "".join(out)


def _label_value(digits: str) -> int:
    """A label's value; past MAX_LABEL's 10 digits, MAX_LABEL + 1 (int() refuses thousands of digits)."""
    return MAX_LABEL + 1 if len(digits.lstrip("0")) > 10 else int(digits)


def _build(stmts: list[_Stmt], rep: _Reporter) -> AndOrGraph:
    tasks = [s for s in stmts if s.kind == "task"]
    if not stmts:
        rep.at(1, 1, 1, "empty file: expected a 'task' statement", hint='start with: task NAME "description"')
        raise AogValidationError(rep.errors)
    if not tasks:
        first = stmts[0]
        tok = first.name or first.keyword
        rep.token(tok, "the file must start with a 'task' statement", hint='add: task NAME "description"')
    elif stmts[0].kind != "task":
        rep.token(tasks[0].name, "the 'task' statement must come first")
    for extra in tasks[1:]:
        rep.token(extra.name, f"a second 'task' statement (the task is {tasks[0].name.value!r})")

    declared: dict[str, tuple[str, Token]] = {}
    for st in stmts:
        if st.kind in ("action", "subtask"):
            if st.name.value in declared:
                kind, first = declared[st.name.value]
                rep.token(st.name, f"{st.name.value!r} is declared twice",
                          hint=f"first declared as {'an' if kind == 'action' else 'a'} {kind} on line {first.line}")
            else:
                declared[st.name.value] = (st.kind, st.name)

    names, suggested = list(declared), []

    def check_ref(tok: Token, role: str) -> bool:
        if tok.value in declared:
            return True
        # A suggestion compares the name with every declared one: for the first few unknown names only,
        # of a readable length (1500 misspellings among 1500 actions took 18 s)
        close = []
        if len(suggested) < MAX_SUGGESTIONS and len(tok.value) <= 80:
            suggested.append(tok.value)
            close = difflib.get_close_matches(tok.value, names, n=1)
        rep.token(tok, f"unknown name {tok.value!r} {role}",
                  hint=f"did you mean {close[0]!r}?" if close else "declare it with 'action' or 'subtask'")
        return False

    actions = [s for s in stmts if s.kind == "action"]
    is_action = {s.name.value for s in actions}

    # Labels: all explicit or none.
    explicit = [s for s in actions if s.label is not None]
    if explicit and len(explicit) != len(actions):
        for s in actions:
            if s.label is None:
                rep.token(s.name, f"action {s.name.value!r} has no label, but other actions have explicit labels",
                          hint="give every action '= INT', or none")
    labels: dict[str, int] = {}
    seen_labels: dict[int, Token] = {}
    for i, s in enumerate(actions):
        value = i if s.label is None else _label_value(s.label.value)
        if value > MAX_LABEL:  # recorded labels are int64, and a model's outputs are indexed by them
            rep.token(s.label, f"label {s.label.value} is too large", hint=f"labels run from 0 to {MAX_LABEL}")
        elif s.label is not None and value in seen_labels:
            rep.token(s.label, f"label {value} is already used by {seen_labels[value].value!r}")
        seen_labels.setdefault(value, s.name)
        labels.setdefault(s.name.value, value)

    # Recurring rules.
    recurring: dict[str, list[str]] = {}
    trigger_of: dict[str, str] = {}
    for st in (s for s in stmts if s.kind == "recur"):
        if not check_ref(st.name, "in a 'recur' statement"):
            continue
        if st.name.value not in is_action:
            rep.token(st.name, f"only an action can recur; {st.name.value!r} is a subtask")
            continue
        recurring.setdefault(st.name.value, [])  # a second statement for it adds its triggers
        for trig in st.triggers:
            if not check_ref(trig, f"among the triggers of {st.name.value!r}"):
                continue
            if trig.value not in is_action:
                rep.token(trig, f"trigger {trig.value!r} is not an action (it is a subtask)")
            elif trig.value == st.name.value:
                rep.token(trig, f"{trig.value!r} cannot trigger itself")
            elif trigger_of.get(trig.value) == st.name.value:
                rep.token(trig, f"{trig.value!r} is already a trigger of {st.name.value!r}", severity="warning",
                          hint="listing it once is enough")
            elif trig.value in trigger_of:
                rep.token(trig, f"{trig.value!r} already triggers {trigger_of[trig.value]!r}",
                          hint="an action can be followed by one recurring action only")
            else:
                trigger_of[trig.value] = st.name.value
                recurring[st.name.value].append(trig.value)
    for rec, triggers in recurring.items():
        for trig in triggers:
            if trig in recurring:
                tok = next(t for s in stmts if s.kind == "recur" and s.name.value == rec for t in s.triggers
                           if t.value == trig)
                rep.token(tok, f"trigger {trig!r} is itself a recurring action")

    # Preconditions, subtasks, goal.
    preconds: dict[str, _Stmt] = {}
    for st in (s for s in stmts if s.kind == "precondition"):
        if not check_ref(st.name, "(a precondition is stated for it)"):
            pass
        elif st.name.value not in is_action:
            rep.token(st.name, f"a precondition can only be given to an action; {st.name.value!r} is a subtask",
                      hint=f"write: subtask {st.name.value} <- ...")
        elif st.name.value in recurring:
            rep.token(st.name, f"recurring action {st.name.value!r} cannot have a precondition",
                      hint="it happens right after its triggers")
        elif st.name.value in preconds:
            first = preconds[st.name.value].name
            rep.token(st.name, f"action {st.name.value!r} has two preconditions",
                      hint=f"the first is on line {first.line}; join them with '&' or '|'")
        else:
            preconds[st.name.value] = st
    goals = [s for s in stmts if s.kind == "goal"]
    if not goals:
        last = stmts[-1]
        tok = last.name or last.keyword
        rep.token(tok, "the task has no goal", hint="add: goal <- EXPR")
    for extra in goals[1:]:
        rep.token(extra.keyword, "a second goal", hint=f"the first is on line {goals[0].keyword.line}")

    exprs = [(s, f"in the precondition of {s.name.value!r}") for s in preconds.values()]
    exprs += [(s, f"in subtask {s.name.value!r}") for s in stmts if s.kind == "subtask"]
    exprs += [(s, "in the goal") for s in goals[:1]]
    for st, role in exprs:
        if st.expr.depth > MAX_NESTING:
            rep.token(st.expr.first_token(), f"expression nested {st.expr.depth} levels deep; at most {MAX_NESTING}")
            continue
        for tok in st.expr.refs():
            if check_ref(tok, role) and tok.value in recurring:
                rep.token(tok, f"recurring action {tok.value!r} cannot be used in an expression",
                          hint="it takes no part in preconditions, subtasks or the goal")

    # Strings, and cycles among the names: reported with the problems above, not once they are fixed.
    texts = {id(st): _unescape(st.text, rep) for st in stmts if st.kind in ("task", "action", "subtask")}

    def name_token(node: str):
        """Where an action's precondition or a subtask is declared (its name in that statement)."""
        if node in preconds:
            return preconds[node].name
        return next(s.name for s in stmts if s.kind == "subtask" and s.name.value == node)

    requires = nx.DiGraph()  # name -> the actions and subtasks that name it
    requires.add_nodes_from(declared)
    for st, _ in exprs:
        if st.kind != "goal" and st.expr.depth <= MAX_NESTING:
            requires.add_edges_from((t.value, st.name.value) for t in st.expr.refs() if t.value in declared)
    for comp in nx.strongly_connected_components(requires):
        if len(comp) == 1 and not requires.has_edge(next(iter(comp)), next(iter(comp))):
            continue
        named = [u for u, _ in nx.find_cycle(requires.subgraph(comp))][::-1]
        named = named[named.index(min(named)):] + named[: named.index(min(named))]
        head = named[0]
        what = "a subtask" if declared[head][0] == "subtask" else "an action"
        rep.token(name_token(head), "cycle: " + " <- ".join(named + [head]),
                  hint=f"{what} cannot (indirectly) require itself")
    if rep.errors:
        raise AogValidationError(sorted(rep.errors, key=lambda d: (d.line, d.column)))  # in file order

    # Build the DiGraph.
    task = tasks[0]
    g = nx.DiGraph(name=task.name.value, description=texts[id(task)])
    for order, st in enumerate(stmts):
        if st.kind == "action":
            g.add_node(st.name.value, kind=NodeKind.ACTION, label=labels[st.name.value],
                       description=texts[id(st)], line=st.name.line,
                       recurring=st.name.value in recurring, triggers=tuple(recurring.get(st.name.value, ())))
        elif st.kind == "subtask":
            g.add_node(st.name.value, kind=NodeKind.SUBTASK, description=texts[id(st)],
                       line=st.name.line, order=order)
    g.add_node(GOAL, kind=NodeKind.GOAL, line=goals[0].keyword.line)
    counter = iter(range(1, 1 << 30))

    def add_expr(expr: _Expr) -> str:
        if expr.op == "ref":
            return expr.token.value
        node_id = f"{'&' if expr.op == 'and' else '|'}{next(counter)}"
        g.add_node(node_id, kind=NodeKind.AND if expr.op == "and" else NodeKind.OR)
        for child in expr.children:
            g.add_edge(add_expr(child), node_id)
        return node_id

    for st, _ in exprs:
        g.add_edge(add_expr(st.expr), GOAL if st.kind == "goal" else st.name.value)
    g.graph["warnings"] = rep.warnings
    g.graph["source"] = rep.filename  # before the plans below, whose errors name the file
    graph = AndOrGraph(g)

    from .algorithms import MAX_PLANS, TooManyPlansError, plans  # local: algorithms needs a built graph

    try:
        needed = set().union(*plans(graph))
    except ExpressionTooDeepError as exc:
        tok = goals[0].keyword if exc.node == GOAL else name_token(exc.node)
        rep.token(tok, f"this requirement nests more than {MAX_DEPTH} levels of alternating '&' and '|' once its "
                  "subtasks are expanded", hint="each '(s | b) & c' step of a chain of subtasks adds two levels: "
                  "write the chain with fewer nested alternatives")
        raise AogValidationError(rep.errors) from None
    except TooManyPlansError:
        rep.token(goals[0].keyword, f"the task has more than {MAX_PLANS} plans (ways to choose among its '|' "
                  "alternatives)", hint="aog computes progress over the plans: merge alternatives that lead "
                  "to the same result into one action")
        raise AogValidationError(rep.errors) from None
    for st in actions:
        if st.name.value not in needed and st.name.value not in recurring:
            rep.token(st.name, f"action {st.name.value!r} is not needed by any plan", severity="warning",
                      hint="it will never be an allowed next action")
    return graph


def parse(text: str, filename: str = "<string>") -> AndOrGraph:
    """Parse ``.aog`` source text.

    Raises :class:`AogSyntaxError` or :class:`AogValidationError` with every problem found;
    warnings are kept in ``graph.graph["warnings"]`` as :class:`Diagnostic` objects.
    """
    if not isinstance(text, str):
        raise TaskGraphError(f"parse takes the text of a .aog file (str); got {type(text).__name__} "
                             "(taskgraph.load reads a file)")
    text = text.replace("\r\n", "\n").replace("\r", "\n")  # lark counts lines by "\n" only: old Mac files too
    rep = _Reporter(filename, text)
    if "\0" in text:
        pos = text.index("\0")
        line = text.count("\n", 0, pos) + 1
        rep.at(line, pos - (text.rfind("\n", 0, pos) + 1) + 1, 1, "NUL byte: this is not a text file")
        raise AogSyntaxError(rep.errors)
    try:
        stmts = _parser().parse(text)
    except lark.exceptions.UnexpectedInput as exc:
        raise _syntax_error(exc, text, rep) from exc
    return _build(stmts, rep)


def load(path: str | os.PathLike) -> AndOrGraph:
    """Read and parse a ``.aog`` file; every failure is a :class:`TaskGraphError` naming the file."""
    filename = os.fspath(path)
    try:
        with open(filename, "rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise TaskGraphError(f"{filename}: error: cannot read the file: {exc.strerror or exc}") from exc
    if len(data) > MAX_FILE_BYTES:  # /dev/zero, or a data file by mistake
        raise TaskGraphError(f"{filename}: error: more than {MAX_FILE_BYTES // 2**20} MiB: not a .aog task file")
    if data.startswith(codecs.BOM_UTF8):  # the signature some editors write (Windows Notepad): not text
        data = data[len(codecs.BOM_UTF8):]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        def lines(raw: bytes) -> bytes:  # line ends as parse() counts them
            return raw.replace(b"\r\n", b"\n").replace(b"\r", b"\n")

        before = lines(data[: exc.start])  # valid UTF-8: the first bad byte is at exc.start
        line = before.count(b"\n") + 1
        column = len(before[before.rfind(b"\n") + 1:].decode("utf-8")) + 1  # in characters, as lark counts
        shown = lines(data).split(b"\n")[line - 1].decode("utf-8", "replace")
        diag = Diagnostic(filename, f"not UTF-8: byte 0x{data[exc.start]:02x} cannot be decoded", line, column,
                          column + 1, shown, hint="save the file as UTF-8")
        raise AogSyntaxError([diag]) from exc
    return parse(text, filename)
