"""`rulealign rules check FILE`: validate a rule table and show what every stage will make of it.

Beyond the file's own checks (schema.py), sampled states over the declared ranges find the two mistakes a table
can hide: a rule no state reaches (an earlier rule covers its condition, or its condition cannot hold within the
ranges) and two thresholds compared with the same reading that can cross (their order flips somewhere in the
params' ranges, so a band edge can lie outside a safety limit). Then it prints, for one sampled state per rule,
the prompt, the rule teacher's trace and the answer grammar.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from .engine import thresholds
from .sample import reading_pairs, sample_params, sample_states
from .schema import RuleTable, RuleTableError, load_table
from .text import answer_grammar, compact_width, render_prompt, teacher_trace

CHECK_STATES = 100_000


def check_crossing(table: RuleTable, n: int = 20_000, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    p = sample_params(table, n, rng)
    th = thresholds(table, p)
    for reading, others in reading_pairs(table).items():
        thr = [o for o in others if o in th]
        for i, a in enumerate(thr):
            for b in thr[i + 1:]:
                less, more = th[a] < th[b], th[a] > th[b]
                if less.any() and more.any():
                    k = int(np.flatnonzero(more if more.sum() <= less.sum() else less)[0])
                    ex = ", ".join(f"{q.name}={p[q.name][k] / q.scale:g}" for q in table.params)
                    raise RuleTableError(
                        Path(table.path).name, f"thresholds {a} and {b}",
                        f"can cross within the declared params: {a} < {b} for some specs and {a} > {b} for others, "
                        f"e.g. {ex} "
                        f"(both are compared with {reading})",
                        "add a constraint (e.g. 'safety_margin > band') or narrow a params range")


def check_reachable(table: RuleTable, n: int = CHECK_STATES, seed: int = 0) -> np.ndarray:
    """Counts of states per rule over n sampled states; a rule no state reaches is an error."""
    s = sample_states(table, n, np.random.default_rng(seed))
    counts = np.bincount(s["rule"], minlength=len(table.rules))
    for r, c in zip(table.rules, counts):
        if c == 0:
            raise RuleTableError(Path(table.path).name, f"rule {r.name}",
                                 f"no state within the declared ranges reaches it ({n:,} sampled states): an earlier "
                                 f"rule covers its condition, or the condition '{r.when_text}' cannot hold",
                                 "rules in an order where each one decides some state")
    return counts


def examples(table: RuleTable, counts_seed: int = 1) -> list[dict[str, Any]]:
    """One sampled state per rule (integer values), for the printout."""
    s = sample_states(table, 4000, np.random.default_rng(counts_seed), rule_fraction=1.0)
    out = []
    for i in range(len(table.rules)):
        rows = np.flatnonzero(s["rule"] == i)
        if len(rows):
            out.append({k: int(v[rows[0]]) for k, v in s.items()})
    return out


def describe(table: RuleTable) -> str:
    lines = [f"rule table {table.name} ({table.path})"]
    for q in table.readings:
        lines.append(f"  reading {q.name}: [{q.range[0]:g}, {q.range[1]:g}] {q.unit}, {q.decimals} decimal(s), "
                     f"shown as {q.short}")
    for q in table.params:
        lines.append(f"  param {q.name}: [{q.range[0]:g}, {q.range[1]:g}] {q.unit}")
    for c, _ in table.constraints:
        lines.append(f"  constraint {c}")
    for t in table.thresholds:
        lines.append(f"  threshold {t.name} = {t.value_text}, shown as {t.short}")
    acts = ", ".join(f"{a.name}={a.text.replace('{unit}', table.unit or '')}" for a in table.actions)
    lines.append(f"  actions ({len(table.actions)}): {acts}" + (f"; unit symbol {table.unit}" if table.unit else ""))
    for i, r in enumerate(table.rules):
        lines.append(f"  rule {i + 1} {r.name}: " + (f"when {r.when_text} " if r.when is not None else "otherwise ")
                     + f"-> {r.then}")
    lines.append("  reward cases: " + ", ".join(f"{k} {v:g}" for k, v in table.rewards.scores().items()))
    lines.append(f"  compact width: {compact_width(table)} integer digits")
    return "\n".join(lines)


def run_check(path: str, n_states: int = CHECK_STATES, show: bool = True) -> RuleTable:
    table = load_table(path)
    check_crossing(table)
    counts = check_reachable(table, n_states)
    if show:
        print(describe(table))
        print(f"\n  sampled states per rule ({n_states:,}): "
              + ", ".join(f"{r.name} {c / n_states:.1%}" for r, c in zip(table.rules, counts)))
        print(f"  answer grammar: {answer_grammar(table)}")
        for st in examples(table):
            rule = table.rules[st["rule"]].name
            print(f"\n--- a state of rule {rule}")
            print("prompt:     " + render_prompt(table, st)[0]["content"])
            print("trace:      " + teacher_trace(table, st).replace("\n", "\n            "))
        print(f"\nrule table {table.name}: OK")
    return table


def main(argv: list[str]) -> int:
    usage = "usage: rulealign rules check FILE [FILE ...]   (a shipped table by name: rulealign rules check thermal)"
    if len(argv) < 2 or argv[0] != "check":
        print(usage, file=sys.stderr)
        return 2
    import yaml

    rc = 0
    for path in argv[1:]:
        try:
            run_check(path)
        except (RuleTableError, FileNotFoundError, ValueError) as e:
            print(f"rulealign rules check: {e}", file=sys.stderr)
            rc = 2
        except yaml.YAMLError as e:  # one line, not a traceback
            print(f"rulealign rules check: {path}: invalid YAML: {' '.join(str(e).split())}", file=sys.stderr)
            rc = 2
    return rc
