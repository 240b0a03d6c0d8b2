"""A rule table: what a controller is, as data (the README's "Rule tables" section is the format's reference).

`load_table(path)` reads a YAML file into a `RuleTable` and checks everything that can be checked without
sampling: known names in every formula and condition, comparisons between quantities shown with the same
decimals, one action per rule, a last rule without a condition, reward cases over known rules and actions.
Each error names the table, the rule or entry and the field (`RuleTableError`). The checks that need
states (a rule no state reaches, thresholds that can cross) are in check.py.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .expr import ExprError, comparisons, names_in, parse_condition, parse_formula

_NAME = re.compile(r"\A[A-Za-z][A-Za-z0-9_]*\Z")
_UNIT_RE = re.compile(r"\A[A-Za-z][A-Za-z_]{0,11}\Z")
PREV = "prev"  # the previous action, in conditions and prompts
KEEP = "keep"  # a rule's `then`: the previous action again
RESERVED = frozenset({PREV, KEEP, "and", "or", "not", "in", "unit"})
TOP_KEYS = ("name", "description", "readings", "params", "constraints", "thresholds", "unit", "actions", "start",
            "rules", "rewards", "reasoning", "plant", "families")


class RuleTableError(ValueError):
    """A rule table entry that is not allowed: `where` names the entry and field."""

    def __init__(self, table: str, where: str, problem: str, allowed: str = "") -> None:
        self.table, self.where, self.problem, self.allowed = table, where, problem, allowed
        super().__init__(f"rule table {table}: {where}: {problem}" + (f"; allowed: {allowed}" if allowed else ""))


@dataclass(frozen=True)
class Quantity:
    """A reading the agent is shown, or a spec parameter a user sets."""

    name: str
    range: tuple[float, float]
    decimals: int = 1
    unit: str = ""
    text: str = ""
    short: str = ""

    @property
    def scale(self) -> int:
        return 10 ** self.decimals


@dataclass(frozen=True)
class Threshold:
    name: str
    formula: Any
    value_text: str
    short: str
    decimals: int
    unit: str = ""

    @property
    def scale(self) -> int:
        return 10 ** self.decimals


@dataclass(frozen=True)
class Action:
    name: str
    text: str  # may hold `{unit}`
    value: int
    drive: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Rule:
    name: str
    when: Any  # parsed condition; None: always (the last rule)
    when_text: str
    then: str  # an action name or KEEP
    says: str = ""
    hints: tuple[str, ...] = ()


@dataclass(frozen=True)
class RewardCase:
    name: str
    score: float
    rule: tuple[str, ...] | None = None
    truth: tuple[str, ...] | None = None
    answer: tuple[str, ...] | None = None
    opposite: bool = False


@dataclass(frozen=True)
class Rewards:
    correct: float = 1.0
    invalid: float = -1.0
    other: float = 0.0
    worse: tuple[RewardCase, ...] = ()

    @property
    def cases(self) -> tuple[str, ...]:
        """Case names in classification order after `correct`: the table's own, then invalid and other."""
        return ("correct", *(c.name for c in self.worse), "invalid", "other")

    def scores(self) -> dict[str, float]:
        return {"correct": self.correct, **{c.name: c.score for c in self.worse}, "invalid": self.invalid,
                "other": self.other}


@dataclass(frozen=True)
class RuleTable:
    name: str
    description: str
    readings: tuple[Quantity, ...]
    params: tuple[Quantity, ...]
    constraints: tuple[tuple[str, Any], ...]
    thresholds: tuple[Threshold, ...]
    unit: str | None
    actions: tuple[Action, ...]
    start: str
    rules: tuple[Rule, ...]
    rewards: Rewards
    reasoning: dict[str, str]
    plant: dict[str, Any]
    families: dict[str, dict[str, Any]]
    path: str = ""

    # lookups
    def reading(self, name: str) -> Quantity:
        return next(q for q in self.readings if q.name == name)

    def param(self, name: str) -> Quantity:
        return next(q for q in self.params if q.name == name)

    def threshold(self, name: str) -> Threshold:
        return next(t for t in self.thresholds if t.name == name)

    def action(self, name: str) -> Action:
        return next(a for a in self.actions if a.name == name)

    def rule(self, name: str) -> Rule:
        return next(r for r in self.rules if r.name == name)

    @property
    def rule_names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self.rules)

    @property
    def action_values(self) -> tuple[int, ...]:
        return tuple(a.value for a in self.actions)

    @property
    def shown(self) -> tuple[str, ...]:
        """Names of the numbers a prompt shows, in order: the readings, then the thresholds."""
        return (*(q.name for q in self.readings), *(t.name for t in self.thresholds))

    def decimals_of(self, name: str) -> int:
        for group in (self.readings, self.params, self.thresholds):
            for q in group:
                if q.name == name:
                    return q.decimals
        raise KeyError(name)

    def short_of(self, name: str) -> str:
        for group in (self.readings, self.thresholds):
            for q in group:
                if q.name == name:
                    return q.short
        return name

    def value_of_action(self, name: str) -> int:
        return self.action(name).value

    def action_of_value(self, value: int) -> Action:
        for a in self.actions:
            if a.value == int(value):
                return a
        raise ValueError(f"action value {value!r}; allowed: {list(self.action_values)}")


def _mapping(table: str, where: str, d: Any) -> dict[str, Any]:
    if not isinstance(d, dict):
        raise RuleTableError(table, where, f"{d!r} is not a mapping", "a YAML mapping of fields")
    return d


def _check_keys(table: str, where: str, d: dict[str, Any], allowed: tuple[str, ...]) -> None:
    unknown = sorted(set(d) - set(allowed))
    if unknown:
        raise RuleTableError(table, f"{where}.{unknown[0]}", "unknown field", ", ".join(allowed))


def _number(table: str, where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise RuleTableError(table, where, f"{v!r} is not a number", "a finite number")
    return float(v)


def _name(table: str, where: str, v: Any) -> str:
    if isinstance(v, bool):
        raise RuleTableError(table, where, f"YAML read a name as the boolean {v} (it does so for yes/no/on/off/"
                             "true/false)", "another name, or the name in quotes")
    if not isinstance(v, str) or not _NAME.match(v) or v in RESERVED:
        raise RuleTableError(table, where, f"name {v!r} is not allowed",
                             f"a letter then letters, digits or _, not one of {sorted(RESERVED)}")
    return v


def _quantity(table: str, where: str, name: str, d: Any) -> Quantity:
    d = _mapping(table, where, d)
    _check_keys(table, where, d, ("range", "decimals", "unit", "text", "short"))
    if "range" not in d:
        raise RuleTableError(table, f"{where}.range", "missing", "[low, high] with low < high")
    r = d["range"]
    if not isinstance(r, (list, tuple)) or len(r) != 2:
        raise RuleTableError(table, f"{where}.range", f"{r!r} is not a pair", "[low, high] with low < high")
    lo, hi = _number(table, f"{where}.range", r[0]), _number(table, f"{where}.range", r[1])
    if not lo < hi:
        raise RuleTableError(table, f"{where}.range", f"[{lo:g}, {hi:g}] is empty", "[low, high] with low < high")
    dec = d.get("decimals", 1)
    if isinstance(dec, bool) or not isinstance(dec, int) or not 0 <= dec <= 3:
        raise RuleTableError(table, f"{where}.decimals", f"{dec!r}", "an integer 0-3")
    short = _name(table, f"{where}.short", d.get("short", name))
    return Quantity(name, (lo, hi), dec, str(d.get("unit", "")), str(d.get("text", "")), short)


def _names(table: str, where: str, v: Any, allowed: set[str], what: str) -> tuple[str, ...]:
    items = v if isinstance(v, (list, tuple)) else [v]
    for x in items:
        if isinstance(x, bool):
            raise RuleTableError(table, where, f"YAML read a name as the boolean {x} (it does so for yes/no/on/off/"
                                 "true/false)", "another name, or the name in quotes")
        if x not in allowed:
            raise RuleTableError(table, where, f"unknown {what} {x!r}", ", ".join(sorted(allowed)))
    return tuple(items)


def table_from_dict(d: Any, source: str = "<table>") -> RuleTable:
    T = Path(source).name if source != "<table>" else source
    d = _mapping(T, "<file>", d)
    _check_keys(T, "<top level>", d, TOP_KEYS)
    for key in ("readings", "actions", "rules"):
        if not d.get(key):
            raise RuleTableError(T, key, "missing or empty", f"a mapping of {key}" if key != "rules" else "a list")
    name = _name(T, "name", d.get("name", Path(source).stem if source != "<table>" else "table"))

    readings = tuple(_quantity(T, f"readings.{k}", _name(T, "readings", k), v)
                     for k, v in _mapping(T, "readings", d["readings"]).items())
    params = tuple(_quantity(T, f"params.{k}", _name(T, "params", k), v)
                   for k, v in _mapping(T, "params", d.get("params") or {}).items())
    param_names = {p.name for p in params}
    seen: dict[str, str] = {}
    for group, qs in (("readings", readings), ("params", params)):
        for q in qs:
            if q.name in seen:
                raise RuleTableError(T, f"{group}.{q.name}", f"the name is also one of {seen[q.name]}",
                                     "a name used once in the table")
            seen[q.name] = group

    # thresholds: formulas over params; decimals from the readings they are compared with (or declared)
    raw_thr = _mapping(T, "thresholds", d.get("thresholds") or {})
    thr_parsed: dict[str, tuple[Any, str, str, Any]] = {}
    for k, v in raw_thr.items():
        where = f"thresholds.{k}"
        _name(T, "thresholds", k)
        if k in seen:
            raise RuleTableError(T, where, f"the name is also one of {seen[k]}", "a name used once in the table")
        seen[k] = "thresholds"
        v = {"value": v} if isinstance(v, (str, int, float)) else _mapping(T, where, v)
        _check_keys(T, where, v, ("value", "short", "decimals"))
        if "value" not in v:
            raise RuleTableError(T, f"{where}.value", "missing", "a formula over params, e.g. 'T_set - band'")
        try:
            f = parse_formula(v["value"])
        except ExprError as e:
            raise RuleTableError(T, f"{where}.value", str(e), "numbers, params, + - * / and parentheses") from None
        bad = names_in(f) - param_names
        if bad:
            raise RuleTableError(T, f"{where}.value", f"unknown name {sorted(bad)[0]!r}",
                                 f"params: {', '.join(sorted(param_names)) or '(none)'}")
        thr_parsed[k] = (f, str(v["value"]), _name(T, f"{where}.short", v.get("short", k)), v.get("decimals"))

    # actions
    unit = d.get("unit")
    if unit is not None and (not isinstance(unit, str) or not _UNIT_RE.match(unit)):
        raise RuleTableError(T, "unit", f"{unit!r}", "one letter or a word of up to 12 letters/underscores")
    actions, values, texts = [], set(), set()
    for i, (k, v) in enumerate(_mapping(T, "actions", d["actions"]).items()):
        where = f"actions.{k}"
        _name(T, "actions", k)
        if k in seen:
            raise RuleTableError(T, where, f"the name is also one of {seen[k]}", "a name used once in the table")
        seen[k] = "actions"
        v = {"text": v} if isinstance(v, str) else _mapping(T, where, v)
        _check_keys(T, where, v, ("text", "value", "drive"))
        text = str(v.get("text", k))
        if "{unit}" in text and unit is None:
            raise RuleTableError(T, f"{where}.text", "uses {unit} but the table has no unit", "set `unit:` at the top")
        if set(text.replace("{unit}", "")) & set("<>/ \t\r\n{}") or not text.replace("{unit}", ""):
            raise RuleTableError(T, f"{where}.text", f"{text!r}", "non-empty, without spaces, < > / or braces")
        value = v.get("value", i)
        if isinstance(value, bool) or not isinstance(value, int) or value in values or value == -99:
            raise RuleTableError(T, f"{where}.value", f"{value!r}", "an integer unique among the actions, not -99")
        key = text.replace("{unit}", "\0")
        if key in texts:
            raise RuleTableError(T, f"{where}.text", f"{text!r} is another action's text", "a text per action")
        values.add(value)
        texts.add(key)
        drive = _mapping(T, f"{where}.drive", v.get("drive") or {})
        actions.append(Action(k, text, value, {a: _number(T, f"{where}.drive.{a}", x) for a, x in drive.items()}))
    if len(actions) < 2:
        raise RuleTableError(T, "actions", f"{len(actions)} action", "at least 2 actions")
    action_names = [a.name for a in actions]
    start = d.get("start", next((a.name for a in actions if a.value == 0), action_names[0]))
    _names(T, "start", start, set(action_names), "action")

    # rules
    reading_names = {q.name for q in readings}
    thr_names = set(thr_parsed)
    dec_of = {q.name: q.decimals for q in readings}
    thr_dec: dict[str, int] = {k: int(v[3]) for k, v in thr_parsed.items() if v[3] is not None}
    thr_unit: dict[str, str] = {}
    unit_of = {q.name: q.unit for q in readings}
    rules: list[Rule] = []
    raw_rules = d["rules"]
    if not isinstance(raw_rules, list):
        raise RuleTableError(T, "rules", "is not a list", "a list of rules in priority order")
    rule_names: set[str] = set()
    for i, r in enumerate(raw_rules):
        r = _mapping(T, f"rules[{i}]", r)
        rn = _name(T, f"rules[{i}].name", r.get("name"))
        where = f"rule {rn}"
        if rn in rule_names or rn in seen:
            raise RuleTableError(T, f"{where}.name", "used twice", "a name used once in the table")
        rule_names.add(rn)
        _check_keys(T, where, r, ("name", "when", "then", "says", "hints"))
        then = r.get("then")
        if then != KEEP and then not in action_names:
            raise RuleTableError(T, f"{where}.then", f"unknown action {then!r}", ", ".join(action_names + [KEEP]))
        when_text = r.get("when")
        node = None
        last = i == len(raw_rules) - 1
        if when_text is None:
            if not last:
                raise RuleTableError(T, f"{where}.when", "missing (only the last rule has no condition)",
                                     "a condition such as 'T >= T_safe_high'")
        else:
            try:
                node = parse_condition(when_text)
            except ExprError as e:
                raise RuleTableError(T, f"{where}.when", str(e), "comparisons joined by and/or/not") from None
            for c in comparisons(node):
                _check_comparison(T, f"{where}.when", c, reading_names, thr_names, action_names, dec_of, thr_dec)
                for x, y in ((c[2], c[3]), (c[3], c[2])) if c[0] == "cmp" else ():
                    if x == ("name", x[1]) and x[1] in reading_names and y[0] == "name" and y[1] in thr_names:
                        thr_unit.setdefault(y[1], unit_of[x[1]])
        hints = r.get("hints") or ()
        hints = (hints,) if isinstance(hints, str) else tuple(str(h) for h in hints)
        rules.append(Rule(rn, node, str(when_text or ""), str(then), str(r.get("says", "")), hints))
    if rules[-1].when is not None:
        raise RuleTableError(T, f"rule {rules[-1].name}.when", "the last rule has a condition, so some states "
                             "would get no action", "no `when` on the last rule (the default)")

    thresholds = tuple(Threshold(k, f, vt, short, thr_dec.get(k, 1), thr_unit.get(k, ""))
                       for k, (f, vt, short, _) in thr_parsed.items())
    constraints = []
    for i, c in enumerate(d.get("constraints") or []):
        try:
            node = parse_condition(c)
        except ExprError as e:
            raise RuleTableError(T, f"constraints[{i}]", str(e), "comparisons over params, e.g. 'margin > band'") \
                from None
        bad = names_in(node) - param_names
        if bad:
            raise RuleTableError(T, f"constraints[{i}]", f"unknown name {sorted(bad)[0]!r}",
                                 f"params: {', '.join(sorted(param_names)) or '(none)'}")
        constraints.append((str(c), node))

    rewards = _rewards(T, d.get("rewards") or {}, set(rule_names), set(action_names))
    reasoning = _mapping(T, "reasoning", d.get("reasoning") or {})
    _check_keys(T, "reasoning", reasoning, ("prev_line", "brief_prev_line", "skip_repeated", "full_width_pairs"))
    for key in ("skip_repeated", "full_width_pairs"):
        if key in reasoning and not isinstance(reasoning[key], bool):
            raise RuleTableError(T, "reasoning", f"{key}={reasoning[key]!r}", "true or false")
    families = _mapping(T, "families", d.get("families") or {})
    plant = _mapping(T, "plant", d.get("plant") or {})
    return RuleTable(name, str(d.get("description", "")).strip(), readings, params, tuple(constraints), thresholds,
                     unit, tuple(actions), str(start), tuple(rules), rewards, {k: str(v) for k, v in reasoning.items()},
                     plant, families, str(source))


def _operand(node: Any) -> str | float:
    if node[0] == "name":
        return node[1]
    if node[0] == "num":
        return node[1]
    if node[0] == "neg" and node[1][0] == "num":
        return -node[1][1]
    return ""  # a formula: not allowed in a condition


def _check_comparison(T: str, where: str, c: Any, readings: set[str], thresholds: set[str], actions: list[str],
                      dec_of: dict[str, int], thr_dec: dict[str, int]) -> None:
    shown = readings | thresholds
    allowed = f"readings {sorted(readings)}, thresholds {sorted(thresholds)}, prev"
    if c[0] == "in":
        if _operand(c[1]) != PREV:
            raise RuleTableError(T, where, "`in [...]` tests the previous action", "prev in [action, ...]")
        _names(T, where, list(c[2]), set(actions), "action")
        return
    _, op, a, b = c
    x, y = _operand(a), _operand(b)
    if PREV in (x, y):
        other = y if x == PREV else x
        if not (isinstance(other, float) or other in actions):
            raise RuleTableError(T, where, f"prev compared with {other!r}", "an action name or a number")
        return
    for v in (x, y):
        if v == "" or isinstance(v, float):
            raise RuleTableError(T, where, "a reading is compared with a number or formula; name the number as a "
                                 "threshold so the prompt shows it", allowed)
        if v not in shown:
            raise RuleTableError(T, where, f"unknown name {v!r}", allowed)
    if x not in readings and y not in readings:
        return
    for reading, other in ((x, y), (y, x)):
        if reading in readings and other in thresholds:
            if other in thr_dec and thr_dec[other] != dec_of[reading]:
                raise RuleTableError(T, where, f"{reading} ({dec_of[reading]} decimals) is compared with {other} "
                                     f"({thr_dec[other]} decimals)", "quantities shown with the same decimals")
            thr_dec[other] = dec_of[reading]
        elif reading in readings and other in readings and dec_of[reading] != dec_of[other]:
            raise RuleTableError(T, where, f"{reading} and {other} are shown with different decimals",
                                 "quantities shown with the same decimals")


def _rewards(T: str, d: Any, rules: set[str], actions: set[str]) -> Rewards:
    d = _mapping(T, "rewards", d)
    _check_keys(T, "rewards", d, ("correct", "invalid", "other", "worse"))
    worse = []
    for i, c in enumerate(d.get("worse") or []):
        c = _mapping(T, f"rewards.worse[{i}]", c)
        _check_keys(T, f"rewards.worse[{i}]", c, ("name", "score", "rule", "truth", "answer", "opposite"))
        n = _name(T, f"rewards.worse[{i}].name", c.get("name"))
        if n in ("correct", "invalid", "other") or n in {w.name for w in worse}:
            raise RuleTableError(T, f"rewards.worse[{i}].name", f"{n!r} is taken", "a new case name")
        kw: dict[str, Any] = {}
        if "rule" in c:
            kw["rule"] = _names(T, f"rewards.worse.{n}.rule", c["rule"], rules, "rule")
        for key in ("truth", "answer"):
            if key in c:
                kw[key] = _names(T, f"rewards.worse.{n}.{key}", c[key], actions, "action")
        if not kw and not c.get("opposite"):
            raise RuleTableError(T, f"rewards.worse.{n}", "matches every wrong answer",
                                 "at least one of rule, truth, answer, opposite")
        worse.append(RewardCase(n, _number(T, f"rewards.worse.{n}.score", c.get("score")),
                                opposite=bool(c.get("opposite", False)), **kw))
    base = {k: _number(T, f"rewards.{k}", d[k]) for k in ("correct", "invalid", "other") if k in d}
    return Rewards(**base, worse=tuple(worse))


def load_table(path: str | Path) -> RuleTable:
    """Read and check a rule table file (a name without a folder looks in the shipped `rules/`)."""
    import yaml

    p = resolve_table_path(path)
    with open(p, encoding="utf-8") as f:
        d = yaml.safe_load(f)
    return table_from_dict(d, str(p))


SHIPPED = Path(__file__).resolve().parents[2] / "rules"


def resolve_table_path(path: str | Path) -> Path:
    p = Path(path)
    if p.is_file():
        return p
    for cand in (SHIPPED / p, SHIPPED / f"{p}.yaml"):
        if cand.is_file():
            return cand
    shipped = sorted(x.stem for x in SHIPPED.glob("*.yaml")) if SHIPPED.is_dir() else []
    raise FileNotFoundError(f"rule table {str(path)!r}: no such file; shipped tables: {shipped}")
