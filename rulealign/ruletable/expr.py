"""The two small languages of a rule table, parsed without `eval`.

- Formulas (a threshold's `value`, a constraint's sides): numbers, parameter names, `+`, `-`, `*`, `/`
  and parentheses, e.g. `T_set - band`, `0.5 * (lo + hi)`.
- Conditions (a rule's `when`, a constraint): comparisons `A op B` with op one of `< <= > >= == !=`,
  joined by `and` / `or`, negated by `not`, grouped by parentheses, e.g.
  `level >= L_alarm or (prev == alarm and level > L_reset)`. `prev in [heat, heat2]` tests membership.

Both parse to small trees of tuples; names stay names (schema.py resolves them against the table).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

OPS = ("<=", ">=", "==", "!=", "<", ">")
_TOKEN = re.compile(r"\s*(?:(?P<num>\d+(?:\.\d+)?|\.\d+)|(?P<name>[A-Za-z_][A-Za-z0-9_]*)"
                    r"|(?P<op><=|>=|==|!=|[<>()+\-*/\[\],]))")


class ExprError(ValueError):
    """A formula or condition that does not parse; the message says where."""


def tokenize(text: str) -> list[tuple[str, str]]:
    if not isinstance(text, str):
        raise ExprError(f"{text!r} is not a text expression")
    out, pos = [], 0
    text = text.rstrip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None or m.end() == pos:
            raise ExprError(f"cannot read {text[pos:].strip()[:20]!r} in {text!r} (at character {pos + 1})")
        kind = m.lastgroup
        out.append((kind, m.group(kind)))
        pos = m.end()
    return out


@dataclass
class _Parser:
    text: str
    toks: list[tuple[str, str]]
    i: int = 0

    def peek(self) -> tuple[str, str] | None:
        return self.toks[self.i] if self.i < len(self.toks) else None

    def take(self, value: str | None = None) -> tuple[str, str]:
        t = self.peek()
        if t is None:
            raise ExprError(f"{self.text!r} ends early" + (f"; expected {value!r}" if value else ""))
        if value is not None and t[1] != value:
            raise ExprError(f"expected {value!r} in {self.text!r}, found {t[1]!r}")
        self.i += 1
        return t

    def done(self) -> None:
        if self.peek() is not None:
            raise ExprError(f"unexpected {self.peek()[1]!r} in {self.text!r}")

    # formulas: sum := prod (('+'|'-') prod)*; prod := unary (('*'|'/') unary)*; unary := '-' unary | atom
    def formula(self) -> Any:
        node = self.product()
        while self.peek() and self.peek()[1] in "+-" and self.peek()[0] == "op":
            op = self.take()[1]
            node = (op, node, self.product())
        return node

    def product(self) -> Any:
        node = self.unary()
        while self.peek() and self.peek()[1] in ("*", "/"):
            op = self.take()[1]
            node = (op, node, self.unary())
        return node

    def unary(self) -> Any:
        t = self.peek()
        if t and t[1] == "-":
            self.take()
            return ("neg", self.unary())
        return self.atom()

    def atom(self) -> Any:
        kind, val = self.take()
        if kind == "num":
            return ("num", float(val))
        if kind == "name" and val not in ("and", "or", "not", "in"):
            return ("name", val)
        if val == "(":
            node = self.formula()
            self.take(")")
            return node
        raise ExprError(f"expected a number or a name in {self.text!r}, found {val!r}")

    # conditions: or := and ('or' and)*; and := not ('and' not)*; not := 'not' not | '(' or ')' | comparison
    def cond_or(self) -> Any:
        node = self.cond_and()
        while self.peek() == ("name", "or"):
            self.take()
            node = ("or", node, self.cond_and())
        return node

    def cond_and(self) -> Any:
        node = self.cond_not()
        while self.peek() == ("name", "and"):
            self.take()
            node = ("and", node, self.cond_not())
        return node

    def cond_not(self) -> Any:
        if self.peek() == ("name", "not"):
            self.take()
            return ("not", self.cond_not())
        if self.peek() == ("op", "(") and self._paren_is_condition():
            self.take("(")
            node = self.cond_or()
            self.take(")")
            return node
        return self.comparison()

    def _paren_is_condition(self) -> bool:
        """Whether the '(' here opens a condition (it holds a comparison or and/or at its own depth)."""
        depth = 0
        for _, val in self.toks[self.i:]:
            if val == "(":
                depth += 1
            elif val == ")":
                depth -= 1
                if depth == 0:
                    return False
            elif depth == 1 and (val in OPS or val in ("and", "or", "not", "in")):
                return True
        return False

    def comparison(self) -> Any:
        left = self.formula()
        t = self.peek()
        if t == ("name", "in"):
            self.take()
            self.take("[")
            items = [self.take()[1]]
            while self.peek() and self.peek()[1] == ",":
                self.take()
                items.append(self.take()[1])
            self.take("]")
            return ("in", left, tuple(items))
        if t is None or t[1] not in OPS:
            raise ExprError(f"expected a comparison ({', '.join(OPS)} or in [...]) in {self.text!r}"
                            + (f", found {t[1]!r}" if t else ""))
        op = self.take()[1]
        return ("cmp", op, left, self.formula())


def parse_formula(text: Any) -> Any:
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        return ("num", float(text))
    p = _Parser(str(text), tokenize(str(text)))
    node = p.formula()
    p.done()
    return node


def parse_condition(text: Any) -> Any:
    p = _Parser(str(text), tokenize(str(text)))
    node = p.cond_or()
    p.done()
    return node


def names_in(node: Any) -> set[str]:
    """Every name a parsed formula or condition refers to (membership items included)."""
    if not isinstance(node, tuple):
        return set()
    if node[0] == "name":
        return {node[1]}
    if node[0] == "in":
        return names_in(node[1]) | {x for x in node[2] if re.match(r"[A-Za-z_]", x)}
    return set().union(*(names_in(c) for c in node[1:] if isinstance(c, tuple)))


def comparisons(node: Any) -> list[Any]:
    """The comparisons of a condition, left to right."""
    if node[0] in ("cmp", "in"):
        return [node]
    return [c for child in node[1:] for c in comparisons(child)]


def formula_text(node: Any) -> str:
    kind = node[0]
    if kind == "num":
        return f"{node[1]:g}"
    if kind == "name":
        return node[1]
    if kind == "neg":
        return f"-{formula_text(node[1])}"
    return f"{formula_text(node[1])} {kind} {formula_text(node[2])}"
