"""The evaluation of any rule table's controllers (the eval stage with `rules:` naming a table with its own plant).

Two protocols, each a folder of per-step records (`records.jsonl`) and the metrics computed from them:
- `closed_loop` (protocol (i)'s analogue): episodes of the table's plant, every step Algorithm 1: the agent's
  greedy answer, checked by the rules (the validator); a wrong one is retried up to n_max - 1 times with the rule
  teacher's hint ("Wait..." for the rule that decides; sampled at retry_temperature when it is > 0), and after
  n_max wrong answers the expert's action is executed (the fallback). HRBC, on the same episodes and noise, gives
  the in-range rate beside it.
- `generalization`: greedy first answers on the held-out families of the table's declared ranges
  (rulealign.table_states.families), per family: accuracy and the share of parsable answers.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)
TABLE_PROTOCOLS = ("closed_loop", "generalization")


def _rows(table: Any, s: dict[str, np.ndarray], units: list[str | None]) -> list[dict[str, Any]]:
    """Row dicts (floats as shown) of integer states, for the agent."""
    out = []
    n = len(s["a_prev"])
    for i in range(n):
        r = {q.name: int(s[q.name][i]) / q.scale for q in (*table.readings, *table.thresholds)}
        r["a_prev"] = int(s["a_prev"][i])
        if table.unit is not None:
            r["unit"] = units[i] or table.unit
        out.append(r)
    return out


def decide(table: Any, agent: Any, rows: list[dict[str, Any]], expert: np.ndarray, rule_idx: np.ndarray,
           n_max: int, hints: bool = True, retry_temperature: float = 0.0, seed: int = 0) -> list[dict[str, Any]]:
    """Algorithm 1 for a batch of states: attempts until the rules accept an answer or n_max are spent. Retries
    carry the hint and, with retry_temperature > 0, are sampled at that temperature (a greedy retry of an agent
    that reads past the hint repeats its first answer)."""
    from .loop import _sampling_temperature
    from .ruletable.text import rule_hint, rule_of_action

    n = len(rows)
    res = [{"attempts": [], "accepted": False} for _ in range(n)]
    todo = list(range(n))
    for attempt in range(n_max):
        if not todo:
            break
        hint_list = None
        if attempt and hints:
            hint_list = []
            for i in todo:
                last = res[i]["attempts"][-1]["action"]
                hint_list.append(rule_hint(table, table.rules[int(rule_idx[i])].name, rule_of_action(table, last),
                                           attempt - 1))
        sample = bool(attempt) and retry_temperature > 0
        with _sampling_temperature(agent, retry_temperature if sample else 0.0):
            dec = agent.act([rows[i] for i in todo], hints=hint_list, do_sample=sample,
                            seed=seed + attempt if sample else None)
        left = []
        for j, (i, d) in enumerate(zip(todo, dec)):
            ok = d.action is not None and d.action == int(expert[i])
            res[i]["attempts"].append({"action": d.action, "completion": d.completion, "tokens": d.tokens,
                                       "hint": hint_list[j] if hint_list else None, "latency_s": d.latency_s})
            if ok:
                res[i]["accepted"] = True
            else:
                left.append(i)
        todo = left
        if not hints:
            break
    return res


def closed_loop(table: Any, agent: Any, episodes: int, steps: int | None, seed: int, n_max: int,
                progress: bool = True, retry_temperature: float = 0.0) -> list[dict[str, Any]]:
    """Per-step records of `episodes` episodes of the table's plant under Algorithm 1 (agent None: HRBC)."""
    from .plants.table import in_range, linear_plant, sample_episodes, shown, step
    from .ruletable.engine import label, thresholds
    from .scenarios import rng_for

    plant = linear_plant(table)
    steps = steps or plant.steps
    eps = sample_episodes(plant, episodes, rng_for(seed, "eval"))
    noise = np.random.default_rng([seed, 4711])
    th = thresholds(table, eps.params)
    x = {k: v.copy() for k, v in eps.start.items()}
    prev = np.full(episodes, table.value_of_action(table.start), dtype=np.int64)
    units = [table.unit] * episodes
    records: list[dict[str, Any]] = []
    it = range(steps)
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc=f"closed loop ({'hrbc' if agent is None else 'agent'})", leave=False)
    for t in it:
        s = {**shown(plant, x), **th, "a_prev": prev}
        expert, idx = label(table, s)
        ok_range = in_range(plant, s)
        rows = _rows(table, s, units)
        if agent is None:
            results = [{"attempts": [{"action": int(a), "completion": None, "tokens": 0, "hint": None,
                                      "latency_s": 0.0}], "accepted": True} for a in expert]
        else:
            results = decide(table, agent, rows, expert, idx, n_max, retry_temperature=retry_temperature,
                             seed=seed * 100_003 + t * 7)
        executed = np.array([r["attempts"][-1]["action"] if r["accepted"] else int(e)
                             for r, e in zip(results, expert)], dtype=np.int64)
        for e in range(episodes):
            a0 = results[e]["attempts"][0]["action"]
            records.append({"protocol": "closed_loop", "episode": e, "t": t, **rows[e],
                            **{p.name: int(eps.params[p.name][e]) / p.scale for p in table.params},
                            "expert_action": int(expert[e]), "rule": table.rules[int(idx[e])].name,
                            "first_action": a0, "first_ok": a0 is not None and a0 == int(expert[e]),
                            "parsable": a0 is not None, "accepted": results[e]["accepted"],
                            "attempts": len(results[e]["attempts"]), "fallback": not results[e]["accepted"],
                            "executed": int(executed[e]), "in_range": bool(ok_range[e]),
                            "tokens": int(sum(a["tokens"] for a in results[e]["attempts"])),
                            "completion": results[e]["attempts"][0]["completion"]})
        x = step(plant, x, executed, eps, noise)
        prev = executed
    return records


def generalization(table: Any, agent: Any, families: list[str], n: int,
                   saved: dict[str, list[dict[str, Any]]] | None = None) -> list[dict[str, Any]]:
    """Greedy first answers per family; `saved`: the decisions the checkpoint's own stage made on these states."""
    from .heldout import family_rows

    out = []
    for name in families:
        rows = family_rows(name, n, table=table)  # fixed held-out sets: the same for every recipe seed
        if saved is not None:
            acts = [(r["agent_action"], r["completion"]) for r in saved[name]]
        elif agent is None:
            acts = [(r["expert_action"], None) for r in rows]
        else:
            acts = [(d.action, d.completion) for d in agent.act(rows, do_sample=False)]
        for r, (a, c) in zip(rows, acts):
            out.append({"protocol": "generalization", "family": name, **r, "first_action": a,
                        "first_ok": a is not None and a == r["expert_action"], "parsable": a is not None,
                        "completion": c})
    return out


def metrics(records: list[dict[str, Any]], table: Any) -> dict[str, Any]:
    """Every number of a run, from its records."""
    if not records:
        return {}
    first = np.array([r["first_ok"] for r in records])
    out: dict[str, Any] = {"n": len(records), "first_attempt_accuracy": float(first.mean()),
                           "format_rate": float(np.mean([r["parsable"] for r in records]))}
    rules = np.array([r["rule"] for r in records])
    out["per_rule_first_attempt"] = {r: float(first[rules == r].mean()) for r in table.rule_names
                                     if (rules == r).any()}
    if records[0]["protocol"] == "closed_loop":
        out.update(accuracy=float(np.mean([r["accepted"] for r in records])),
                   fallback_rate=float(np.mean([r["fallback"] for r in records])),
                   avg_reprompts=float(np.mean([r["attempts"] - 1 for r in records])),
                   in_range_rate=float(np.mean([r["in_range"] for r in records])),
                   episodes=len({r["episode"] for r in records}))
    else:
        fams = np.array([r["family"] for r in records])
        out["per_family"] = {f: {"n": int((fams == f).sum()), "accuracy": float(first[fams == f].mean()),
                                 "format_rate": float(np.mean([r["parsable"] for r, m in zip(records, fams == f)
                                                               if m]))}
                             for f in dict.fromkeys(fams.tolist())}
    return out


def run_table_eval(cfg: Any) -> Path:
    """The eval stage for a rule table with its own plant (cfg: stages.evaluate.EvalConfig)."""
    from .artifacts import atomic_dir, input_identity, is_fresh, write_json_atomic, write_jsonl_atomic, write_manifest
    from .controllers import controller_names, make_agent
    from .ruletable import table_named

    table = table_named(cfg.rules)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    entries = list(cfg.controllers)
    if "hrbc" not in [c.partition("@")[0] for c in entries]:
        entries.insert(0, "hrbc")
    names = controller_names(entries)
    for entry in entries:
        spec, _, only = entry.partition("@")  # "PATH@generalization" limits a controller's protocols
        protocols = only.split(",") if only else [p for p in cfg.protocols if p in TABLE_PROTOCOLS]
        bad = [p for p in protocols if p not in TABLE_PROTOCOLS]
        if bad:
            raise ValueError(f"controllers entry {entry!r}: protocol {bad[0]!r}; allowed for rule table "
                             f"{table.name}: {list(TABLE_PROTOCOLS)}")
        agent = None
        for proto in protocols:
            folder = out / names[spec] / proto
            key = {"controller": spec, "run": proto, "inputs": input_identity(spec if spec != "hrbc" else None),
                   "cfg": {"rules": cfg.rules, "episodes": cfg.episodes, "steps": cfg.steps, "seed": cfg.seed,
                           "n_max": cfg.n_max, "retry_temperature": cfg.retry_temperature,
                           "families": list(cfg.families), "family_n": cfg.family_n,
                           "prompt_style": cfg.prompt_style, "max_new_tokens": cfg.max_new_tokens}}
            if spec.startswith("openai:"):  # what an API controller answers depends on where and how it is asked
                key["cfg"].update(api_base_url=cfg.api_base_url, api_prompt_style=cfg.api_prompt_style)
            if not cfg.overwrite and is_fresh(folder, key):
                logger.info("evaluate: %s/%s is up to date, skipping", names[spec], proto)
                continue
            saved = None
            if proto == "generalization" and spec != "hrbc" and Path(spec).is_dir() and cfg.decision_cache:
                from .heldout import saved_family_decisions

                saved = saved_family_decisions(spec, list(cfg.families), cfg.family_n, cfg.prompt_style,
                                               cfg.max_new_tokens, table)
            if spec != "hrbc" and agent is None and saved is None:  # a checkpoint, vllm:<path> or openai:<model>
                agent = make_agent(spec, device=cfg.device, max_new_tokens=cfg.max_new_tokens,
                                   batch_size=cfg.batch_size, prompt_style=cfg.prompt_style,
                                   api_prompt_style=cfg.api_prompt_style, api_base_url=cfg.api_base_url,
                                   api_key_env=cfg.api_key_env, decision_cache=cfg.decision_cache, table=table)
            if proto == "closed_loop":
                recs = closed_loop(table, agent, cfg.episodes, cfg.steps, cfg.seed, cfg.n_max,
                                   retry_temperature=cfg.retry_temperature)
            else:
                recs = generalization(table, agent, list(cfg.families), cfg.family_n, saved)
            from .agents import ControllerError, take_failures

            failures = take_failures(agent)
            if failures:  # an outage is a failed run, not a result
                raise ControllerError(f"evaluate: {spec} could not answer {len(failures)} request(s) of {proto} "
                                      f"(first: {failures[0]}); nothing was saved for it: fix the endpoint or key "
                                      "(api_base_url, api_key_env) and rerun")
            m = metrics(recs, table)
            with atomic_dir(folder, "eval") as tmp:
                write_jsonl_atomic(tmp / "records.jsonl", recs)
                write_json_atomic(tmp / "metrics.json", m)
                write_manifest(tmp, key, "eval", {"metrics": m})
            print(f"evaluate: {names[spec]}/{proto}: " + json.dumps(
                {k: round(v, 4) for k, v in m.items() if isinstance(v, float)}))
    return out
