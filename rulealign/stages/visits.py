"""The closed loop's own states, and the action agent's verified answers on them (docs/method.md §6, stage 4b).

Under protocol (i) the rules validator passes only the expert's action, and when the agent fails the expert's is
executed: every step executes the expert's action, so protocol (i)'s trajectories are the expert's own, whatever
the agent. This stage rolls the expert's closed loop over scenarios of protocol (i)'s kinds drawn from a seed stream
no evaluation uses (`visits`), and counts the steps each distinct state holds. Those counts are uneven: a loop
that saturates at a safety limit reads the same few states for a hundred steps or more, so one state the agent
gets wrong there can decide protocol (i).

The agent answers each distinct state once, greedy. Where its answer is not the rules' own trace to its end, it
samples `samples` more at `temperature` and keeps the first that is (verified: the trace is computed from the
state, never a teacher call). The `train` split holds `rows` rows drawn over the loop's steps (a state held for
many steps drawn as often), each the agent's own verified completion of its state; states the agent never answered
on the trace give no row. An SFT stage can train on them beside its teacher rows (`extra_train_data`); in the
paper recipe's hint refresh they made protocol (i) worse (docs/method.md §6, 4b), so no recipe does. The
`visits` split keeps every distinct state with its step count and the agent's greedy answer, so the stage's
statistics are protocol (i)'s first-attempt accuracy on these scenarios and the states that would hold it.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..artifacts import dataset_card, input_identity, is_fresh, save_dataset_dir

logger = logging.getLogger(__name__)


@dataclass
class VisitsConfig:
    model: str = field(default="runs/tiny-cpu/grpo", metadata={"help": "Action agent checkpoint asked."})
    out: str = field(default="runs/tiny-cpu/visits", metadata={"help": "Output folder (a DatasetDict on disk)."})
    rules: str = field(default="thermal", metadata={
        "help": "The rule table (a file or a shipped name) whose expert drives the loop and whose trace verifies."})
    seed: int = field(default=7, metadata={"help": "Root seed (the 'visits' stream: no evaluation draws from it)."})
    scenario_kinds: list[str] = field(default_factory=lambda: ["paper", "feasible"], metadata={
        "help": "Thermal plant: the scenario generators of the episodes (protocol (i) runs paper and feasible). A "
                "table with its own plant draws its episodes from the plant's declared ranges."})
    episodes: int = field(default=30, metadata={"help": "Episodes per scenario kind (a table's plant: in all)."})
    steps: int = field(default=500, metadata={"help": "Steps per episode (protocol (i): 500)."})
    band: float = field(default=2.0, metadata={"help": "Thermal plant: the spec band of the episodes (degC)."})
    safety_margin: float = field(default=5.0, metadata={"help": "Thermal plant: the spec safety margin (degC)."})
    samples: int = field(default=8, metadata={
        "help": "Sampled tries for each state whose greedy answer is off the rules' trace (0: greedy answers only)."})
    temperature: float = field(default=1.0, metadata={"help": "Temperature of the sampled tries."})
    rows: int = field(default=2000, metadata={
        "help": "Training rows drawn over the loop's steps (with replacement: a state held for k steps is drawn "
                "about k times as often as one held once); rows of states with no verified answer are dropped."})
    batch_size: int = field(default=512, metadata={"help": "Generate batch size."})
    max_new_tokens: int = field(default=160, metadata={"help": "Completion budget."})
    device: str | None = field(default=None, metadata={"help": "cpu / cuda."})
    prompt_style: str = field(default="compact", metadata={"help": "Action agent prompt style (compact | full)."})
    overwrite: bool = field(default=False, metadata={"help": "Rebuild even if fresh."})

    def __post_init__(self) -> None:
        from ..ruletable import table_named
        from ..scenarios import SCENARIO_KINDS
        from ..text import PROMPT_STYLES

        table_named(self.rules)
        bad = [k for k in self.scenario_kinds if k not in SCENARIO_KINDS]
        if bad or not self.scenario_kinds:
            raise ValueError(f"visits: scenario_kinds={self.scenario_kinds!r}; allowed: a non-empty list of "
                             f"{list(SCENARIO_KINDS)}")
        for name in ("episodes", "steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"visits: {name}={getattr(self, name)}; allowed: an integer >= 1")
        for name in ("samples", "rows"):
            if getattr(self, name) < 0:
                raise ValueError(f"visits: {name}={getattr(self, name)}; allowed: an integer >= 0")
        if not self.temperature > 0:
            raise ValueError(f"visits: temperature={self.temperature!r}; allowed: a number > 0")
        if self.prompt_style not in PROMPT_STYLES:
            raise ValueError(f"visits: prompt_style={self.prompt_style!r}; allowed: {list(PROMPT_STYLES)}")


def expert_visits(table: Any, cfg: VisitsConfig) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Every step of the expert's closed loop as integer states (the table's layout), and each step's episode."""
    from ..scenarios import rng_for

    rng = rng_for(cfg.seed, "visits")
    if table.plant.get("kind") == "thermal":
        from ..plants.base import rollout_hrbc
        from ..scenarios import sample_scenarios
        from ..spec import to_tenths

        parts, episode, first = [], [], 0
        for kind in cfg.scenario_kinds:
            scn = sample_scenarios(cfg.episodes, cfg.steps, seed=int(rng.integers(2**31)), stream="visits", kind=kind)
            r = rollout_hrbc(scn, cfg.band, cfg.safety_margin)
            B, S = r.T.shape
            s = {"T": to_tenths(r.T).reshape(-1), "a_prev": r.a_prev.reshape(-1)}
            s.update({k: np.repeat(np.asarray(v, dtype=np.int64), S) for k, v in r.thresholds.items()})
            parts.append(s)
            episode.append(np.repeat(np.arange(first, first + B), S))
            first += B
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}, np.concatenate(episode)
    if not table.plant:
        raise ValueError(f"visits: rule table {table.name} declares no plant: its closed loop has no states to visit")
    from ..plants.table import linear_plant, rollout_expert, sample_episodes

    plant = linear_plant(table)
    r = rollout_expert(plant, sample_episodes(plant, cfg.episodes, rng), cfg.steps, rng)
    keep = (*(q.name for q in (*table.readings, *table.thresholds)), "a_prev")
    return {k: r[k] for k in keep}, np.repeat(np.arange(cfg.episodes), cfg.steps)


def verified_answers(agent: Any, rows: list[dict[str, Any]], traces: list[str], samples: int, seed: int
                     ) -> tuple[list[Any], list[str | None], list[str]]:
    """The greedy decisions, each state's first completion on the rules' trace (greedy first, then up to `samples`
    sampled tries; None: none was), and where it came from ('greedy', 'sampled', '')."""
    from ..grpo.rows import rule_divergence

    greedy = agent.act(rows, do_sample=False)
    answer: list[str | None] = [None] * len(rows)
    source = [""] * len(rows)
    for i, d in enumerate(greedy):
        if rule_divergence(d.completion, traces[i]) is None:
            answer[i], source[i] = d.completion.strip(), "greedy"
    for k in range(samples):
        todo = [i for i, a in enumerate(answer) if a is None]
        if not todo:
            break
        for i, d in zip(todo, agent.act([rows[i] for i in todo], do_sample=True, seed=seed + k)):
            if rule_divergence(d.completion, traces[i]) is None:
                answer[i], source[i] = d.completion.strip(), "sampled"
    return greedy, answer, source


def run_visits(cfg: VisitsConfig) -> Path:
    from datasets import Dataset, DatasetDict

    from ..agents import ActionAgent, TransformersBackend
    from ..ruletable import table_named
    from ..ruletable.rows import prompt_keys, to_columns
    from ..teachers import RuleTeacher

    out = Path(cfg.out)
    key = {"visits": cfg, "inputs": input_identity(cfg.model)}
    if not cfg.overwrite and is_fresh(out, key):
        logger.info("visits: %s is up to date, skipping", out)
        return out
    t0 = time.perf_counter()
    table = table_named(cfg.rules)
    s, episode = expert_visits(table, cfg)
    n_steps = len(episode)
    # distinct states by what the prompt shows (integers), each rendered once, not once a step
    shown = np.stack([np.asarray(s[q], dtype=np.int64) for q in (*table.shown, "a_prev")], axis=1)
    _, first, inverse, held = np.unique(shown, axis=0, return_index=True, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    pairs = np.unique(np.stack([inverse, episode]), axis=1)  # (state, episode) pairs that occur
    episodes_of = np.bincount(pairs[0], minlength=len(first))
    cols = to_columns(table, {k: np.asarray(v)[first] for k, v in s.items()}, cfg.prompt_style)
    text = [p[-1]["content"] for p in cols["prompt"]]
    keys = (*prompt_keys(table), "expert_action", "rule")
    rows = [{k: cols[k][i] for k in keys} for i in range(len(first))]
    teacher = RuleTeacher("digits", table=table)
    traces = [teacher.trace(r) for r in rows]
    backend = TransformersBackend.from_path(cfg.model, cfg.device, max_new_tokens=cfg.max_new_tokens,
                                            batch_size=cfg.batch_size, temperature=cfg.temperature)
    agent = ActionAgent(backend, cfg.prompt_style, table=table)
    greedy, answer, source = verified_answers(agent, rows, traces, cfg.samples, cfg.seed)
    right = np.array([d.action == r["expert_action"] for d, r in zip(greedy, rows)])
    has = np.array([a is not None for a in answer])
    rng = np.random.default_rng([int(cfg.seed), 4242])
    drawn = inverse[rng.integers(0, n_steps, cfg.rows)] if cfg.rows else np.zeros(0, dtype=np.int64)
    drawn = drawn[has[drawn]]
    prompts = [cols["prompt"][j] for j in drawn.tolist()]
    train = {k: [rows[j][k] for j in drawn.tolist()] for k in keys}
    train.update(prompt=prompts, completion=[[{"role": "assistant", "content": answer[j]}] for j in drawn.tolist()],
                 steps_held=held[drawn].tolist(), source=[source[j] for j in drawn.tolist()])
    visits_cols: dict[str, Any] = {k: [r[k] for r in rows] for k in keys}
    visits_cols.update(steps_held=held.tolist(), episodes=episodes_of.tolist(),
                       completion=[d.completion for d in greedy], agent_action=[d.action for d in greedy],
                       right=right.tolist(), verified=[src == "greedy" for src in source], answer_source=source)
    wrong = np.flatnonzero(~right)
    worst = wrong[np.argsort(-held[wrong], kind="stable")][:5]
    stats = {
        "steps": n_steps, "distinct states": len(rows),
        "first-attempt accuracy over steps": round(float(held[right].sum() / n_steps), 5),
        "first-attempt accuracy over distinct states": round(float(right.mean()), 5),
        "wrong states": int(len(wrong)), "steps on wrong states": int(held[wrong].sum()),
        "states off the trace, rescued by sampling": int(sum(src == "sampled" for src in source)),
        "states with no verified answer": int((~has).sum()), "steps on them": int(held[~has].sum()),
        "rows": len(drawn), "rows sampled": int(sum(source[j] == "sampled" for j in drawn.tolist())),
        "seconds": round(time.perf_counter() - t0, 1),
    }
    for j in worst.tolist():
        stats[f"wrong: {text[j]}"] = f"{int(held[j])} steps, rule {rows[j]['rule']}, agent " \
                                                 f"{greedy[j].action}, {source[j] or 'no verified answer'}"
    card = dataset_card(
        f"rulealign closed-loop visits ({table.name})",
        "The states the expert's closed loop visits on scenarios of protocol (i)'s kinds (a seed stream no evaluation "
        "uses), each with the steps it holds, and the action agent's own verified answers on them: `train` holds "
        "rows drawn over the loop's steps, each the agent's completion that is the rules' trace to its end; `visits` "
        "every distinct state with the agent's greedy answer.", cfg, stats)
    save_dataset_dir(DatasetDict({"train": Dataset.from_dict(train), "visits": Dataset.from_dict(visits_cols)}),
                     out, key, "visits", card, {"stats": stats})
    acc = 100 * stats["first-attempt accuracy over steps"]
    print(f"visits: {len(rows)} distinct states over {n_steps} steps; first attempt {acc:.2f} % of steps "
          f"({len(wrong)} wrong states holding {stats['steps on wrong states']} steps); "
          f"{stats['states off the trace, rescued by sampling']} rescued by sampling, "
          f"{stats['states with no verified answer']} without a verified answer; {len(drawn)} rows")
    return out
