"""Stage 8 (docs/method.md §7): the evaluation protocols, never mixed, each a unit of `rulealign.protocols`
(closed_loop (i), benchmark (ii), remap (iii), generalization, tclab).

Each run writes its per-step records as a dataset under `<out>/<controller>/<run>/`, with the HRBC
reference on the same scenarios, and a summary computed from those records.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..artifacts import atomic_dir, file_digest, input_identity, is_fresh, write_json_atomic, write_manifest
from ..controllers import controller_name, controller_names  # noqa: F401  (the eval stage's names)
from ..controllers import make_agent as _make_agent
from ..loop import LoopConfig, run_closed_loops
from ..metrics import in_range_of_rollout, summarize
from ..plants.base import rollout_hrbc
from ..plants.thermal import PlantParams
from ..protocols import PROTOCOLS, REGISTRY, protocol_of
from ..protocols import tclab as tclab_protocol
from ..reprompting import arm_name, make_reprompt
from ..scenarios import Scenarios
from ..spec import validate_unit

logger = logging.getLogger(__name__)


def _families() -> list[str]:
    from ..states import FAMILIES

    return list(FAMILIES)


@dataclass
class EvalConfig:
    out: str = field(default="runs/eval", metadata={"help": "Output folder."})
    rules: str = field(default="thermal", metadata={
        "help": "The rule table (a file or a shipped name). A table with its own (linear) plant is evaluated by "
                "rulealign.table_eval: its closed loop and its held-out families."})
    controllers: list[str] = field(default_factory=lambda: ["hrbc"], metadata={
        "help": "Each: 'hrbc', a local checkpoint path, 'vllm:<path>' (vLLM in-process) or 'openai:<model>' "
                "(OpenAI-compatible endpoint); '@closed_loop,benchmark' after it limits its protocols."})
    protocols: list[str] = field(default_factory=lambda: list(PROTOCOLS), metadata={"help": f"Of {list(PROTOCOLS)}."})
    episodes: int = field(default=30, metadata={"help": "Experiments per scenario set."})
    steps: int = field(default=500, metadata={"help": "Steps per experiment."})
    feasible: bool = field(default=True, metadata={"help": "Also run the feasible scenario set (docs/method.md §7)."})
    remap_episodes: int | None = field(default=None, metadata={"help": "Experiments for remap (default: episodes)."})
    remap_steps: int | None = field(default=None, metadata={"help": "Steps for remap (default: steps)."})
    starts_steps: int = field(default=200, metadata={"help": "Steps of the cold/hot-start runs (0: skip)."})
    benchmark_states: int = field(default=1500, metadata={"help": "States of protocol (ii) (the first N of the set)."})
    latency_states: int = field(default=100, metadata={
        "help": "Protocol (ii): also decide the first N states one at a time (batch 1, the paper's mode) for the "
                "latency per decision (p50/p95/p99); the batched run gives the throughput. 0: skip."})
    benchmark_set: str = field(default="benchmark", metadata={
        "help": "Protocol (ii)'s states: a published set of data/ by name ('benchmark'), the path of a states.jsonl, "
                "or 'generate' (draw benchmark_states from the benchmark seed stream with this config's band/margin)."})
    seed: int = field(default=7, metadata={"help": "Root seed (eval / feasible / benchmark streams)."})
    n_max: int = field(default=3, metadata={"help": "Attempts per step."})
    reprompt: str = field(default="rule", metadata={"help": "'rule', 'empty' (plain retry), 'none' (no retry), "
                                                            "'api', or a reprompt-agent checkpoint path."})
    retry_temperature: float = field(default=0.0, metadata={"help": "Sampling temperature of retries (0: greedy)."})
    reprompt_compare: list[str] = field(default_factory=list, metadata={
        "help": "Reprompt agents replayed on protocol (i)'s wrong first answers of every model controller, in one "
                "run (each: 'rule', 'empty', 'api' or a reprompt-agent checkpoint path); [] skips it."})
    reprompt_compare_controllers: list[str] = field(default_factory=list, metadata={
        "help": "The controllers (by name: a checkpoint folder's name, e.g. 'refresh') whose protocol (i) wrong first "
                "answers the reprompt comparison replays; [] every model controller with protocol (i)."})
    reprompt_compare_temperatures: list[float] = field(default_factory=lambda: [0.0, 1.0], metadata={
        "help": "Retry decodings of the reprompt comparison (0: greedy), each run for every reprompt agent."})
    remap_unit: str = field(default="F", metadata={"help": "Unit symbol of protocol (iii)."})
    families: list[str] = field(default_factory=lambda: list(_families()),
                                metadata={"help": "Generalization families (data/generalization) of the "
                                                  "'generalization' protocol: greedy first answers, per family."})
    family_n: int = field(default=1000, metadata={"help": "States per generalization family (the first N)."})
    tclab_episodes: int = field(default=10, metadata={"help": "tclab protocol: episodes (setpoints U[30, 55])."})
    tclab_steps: int = field(default=360, metadata={"help": "tclab protocol: steps per episode (x sample time)."})
    tclab_sample_time: float = field(default=5.0, metadata={"help": "tclab protocol: seconds per step."})
    tclab_heater_step: float = field(default=5.0, metadata={"help": "tclab protocol: heater power (%) per action "
                                                                    "unit, around the steady-state feed-forward."})
    remap_validators: list[str] = field(default_factory=lambda: ["none", "twin"],
                                        metadata={"help": "Validators of protocol (iii) runs."})
    prompt_style: str = field(default="compact", metadata={"help": "Prompt style of local models."})
    api_prompt_style: str = field(default="full", metadata={"help": "Prompt style of API models."})
    api_base_url: str | None = field(default=None, metadata={"help": "OpenAI-compatible endpoint of API models."})
    api_key_env: str = field(default="OPENAI_API_KEY", metadata={"help": "Env var with the API key."})
    batch_size: int = field(default=256, metadata={"help": "Generate batch size of local models."})
    max_new_tokens: int = field(default=160, metadata={"help": "Completion budget of local models."})
    band: float = field(default=2.0, metadata={"help": "Spec band."})
    safety_margin: float = field(default=5.0, metadata={"help": "Spec safety margin."})
    device: str | None = field(default=None, metadata={"help": "cpu / cuda."})
    decision_cache: bool = field(default=True, metadata={
        "help": "Local models answer a greedy, hint-free prompt they answered before from a cache (closed loops "
                "revisit states; the record keeps the producing call's latency and says cached). Never used for "
                "the batch-1 latency run, sampled retries or hinted retries."})
    strict_spec_range: bool = field(default=False, metadata={
        "help": "Stop when a state lies outside the spec range a checkpoint was trained on (default: warn, count)."})
    lockstep_pool: bool = field(default=False, metadata={
        "help": "Run protocol (i), the starts and protocol (iii) of a controller in one lockstep pool (one batched "
                "call per step and attempt for all). Records and metrics stay per protocol, except latency, which "
                "is that of the shared, larger calls. Saves wall time wherever a call has a per-call overhead (a GPU; "
                "on the 2-core CPU too, docs/results.md). The latency per step it reports is the pooled call's."})
    overwrite: bool = field(default=False, metadata={"help": "Rerun finished runs."})

    def __post_init__(self) -> None:
        bad = [p for p in self.protocols if p not in PROTOCOLS]
        if bad:
            raise ValueError(f"protocols entry {bad[0]!r}; allowed: {list(PROTOCOLS)}")
        from ..ruletable import default_table, table_named

        table = table_named(self.rules)
        if table is default_table():
            from ..states import FAMILIES
        else:
            from ..table_states import families

            FAMILIES = families(table)
            if self.families == _families():
                self.families = list(FAMILIES)
        bad = [f for f in self.families if f not in FAMILIES]
        if bad:
            raise ValueError(f"families entry {bad[0]!r}; allowed: {list(FAMILIES)}")
        for v in self.remap_validators:
            if v not in ("none", "twin", "rules"):
                raise ValueError(f"remap_validators entry {v!r}; allowed: ['none', 'twin', 'rules']")
        validate_unit(self.remap_unit)
        for v in self.reprompt_compare:
            if v == "none" or not v.strip():
                raise ValueError(f"reprompt_compare entry {v!r}; allowed: 'rule', 'empty', 'api' or a checkpoint path")
        models = [n for n in controller_names(self.controllers).values() if n != "hrbc"]
        bad = [c for c in self.reprompt_compare_controllers if c not in models]
        if bad:
            raise ValueError(f"reprompt_compare_controllers entry {bad[0]!r} is not a model controller of this run; "
                             f"allowed: {models}")
        if any(t < 0 for t in self.reprompt_compare_temperatures):
            raise ValueError(f"reprompt_compare_temperatures {self.reprompt_compare_temperatures}; allowed: >= 0")
        if self.episodes < 1 or self.steps < 1 or self.benchmark_states < 1:
            raise ValueError("episodes, steps and benchmark_states must be integers >= 1")
        if self.tclab_episodes < 1 or self.tclab_steps < 1:
            raise ValueError(f"tclab_episodes={self.tclab_episodes}, tclab_steps={self.tclab_steps}; allowed: "
                             "integers >= 1")
        tclab_protocol.plant(self)  # validates the heater map and sample time


# EvalConfig fields that cannot change a run's records: where they go, whether finished runs are redone, which
# controllers and protocols are run (each run is keyed on its own), the reprompt comparison (keyed apart), and
# API fields (part of the key of API controllers only)
RUN_NEUTRAL_FIELDS = frozenset({"out", "overwrite", "controllers", "protocols", "reprompt_compare",
                                "reprompt_compare_controllers", "reprompt_compare_temperatures", "api_base_url",
                                "api_prompt_style", "api_key_env", "strict_spec_range"})


def run_key(cfg: EvalConfig, spec: str, run: str, opts: dict[str, Any]) -> dict[str, Any]:
    """What makes one run's records: the controller and its reprompt agent by content, the run's options, every
    EvalConfig field but RUN_NEUTRAL_FIELDS, an API controller's endpoint and prompt style, and the content of the
    data files its protocol reads."""
    from dataclasses import fields

    key: dict[str, Any] = {"controller": spec, "run": run, "opts": opts,
                           "inputs": input_identity(spec, opts["reprompt"]),
                           "cfg": {f.name: getattr(cfg, f.name) for f in fields(cfg)
                                   if f.name not in RUN_NEUTRAL_FIELDS}}
    if spec.startswith("openai:"):  # what an API controller answers depends on where and how it is asked
        key["cfg"].update(api_base_url=cfg.api_base_url, api_prompt_style=cfg.api_prompt_style)
    proto = protocol_of(run)
    if proto.data_files is not None:  # the states it reads, by content (a published set or a user's file)
        key["data"] = {str(f): file_digest(f) for f in proto.data_files(cfg)}
    return key


def _check_answered(agent: Any, spec: str, run: str) -> None:
    """An evaluation whose controller could not answer (an outage, an auth error) is a failed run, not a result."""
    from ..agents import ControllerError, take_failures

    failures = take_failures(agent)
    if failures:
        raise ControllerError(f"evaluate: {spec} could not answer {len(failures)} request(s) of {run} (first: "
                           f"{failures[0]}); nothing was saved for it: fix the endpoint or key "
                           "(api_base_url, api_key_env) and rerun")


def make_agent(spec: str, cfg: EvalConfig) -> Any:
    return _make_agent(spec, device=cfg.device, max_new_tokens=cfg.max_new_tokens, batch_size=cfg.batch_size,
                       prompt_style=cfg.prompt_style, api_prompt_style=cfg.api_prompt_style,
                       api_base_url=cfg.api_base_url, api_key_env=cfg.api_key_env,
                       strict_spec_range=cfg.strict_spec_range, decision_cache=cfg.decision_cache)


def _save_run(folder: Path, records: list[dict[str, Any]], key: Any, extra: dict[str, Any]) -> dict[str, Any]:
    from datasets import Dataset

    with atomic_dir(folder, "evaluate") as tmp:
        Dataset.from_list(records).save_to_disk(str(tmp / "records"))
        summary = {**extra, **summarize(records)}
        for s in sorted({r["scenario_set"] for r in records if r["scenario_set"]}):
            summary[f"set:{s}"] = summarize([r for r in records if r["scenario_set"] == s])
        write_json_atomic(tmp / "summary.json", summary)
        write_manifest(tmp, key, "evaluate", {"run": extra.get("run")})
    return summary


def _hrbc_reference(scn: Scenarios, names: list[str], cfg: EvalConfig, plant: Any = None) -> dict[str, Any]:
    """HRBC's IRR per scenario set on the same scenarios and plant (a fresh one of the run's kind)."""
    r = rollout_hrbc(scn, cfg.band, cfg.safety_margin, plant or PlantParams())
    names_arr = np.array(names)
    out = {}
    for s in sorted(set(names)):
        m = names_arr == s
        irr, irr_after = in_range_of_rollout(r.T[m], r.thresholds["T_low"][m], r.thresholds["T_high"][m])
        out[s] = {"in_range_rate": irr, "in_range_rate_after": irr_after}
    return out


def run_evaluate(cfg: EvalConfig) -> Path:
    from ..ruletable import default_table, table_named

    if table_named(cfg.rules) is not default_table():
        from ..table_eval import run_table_eval

        return run_table_eval(cfg)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    controllers = list(cfg.controllers)
    # HRBC on the same scenarios is the reference of every IRR (and cheap)
    if not any(c.partition("@")[0] == "hrbc" for c in controllers):
        controllers.insert(0, "hrbc")
    names = controller_names(controllers)
    for entry in controllers:
        spec, _, only = entry.partition("@")  # "PATH@benchmark,closed_loop" limits a controller's protocols
        protocols = only.split(",") if only else cfg.protocols
        bad = [p for p in protocols if p not in PROTOCOLS]
        if bad:
            raise ValueError(f"controllers entry {entry!r}: protocol {bad[0]!r}; allowed: {list(PROTOCOLS)}")
        name = names[spec]
        agent = None
        runs = [r for pname, proto in REGISTRY.items() if pname in protocols for r in proto.runs(cfg, spec)]
        todo = []
        for run, opts in runs:
            if spec == "hrbc" and opts["reprompt"] != "none":
                # hints cannot change a rule controller's answer: writing them would only cost time
                opts = {**opts, "reprompt": "none"}
            folder = out / name / run
            key = run_key(cfg, spec, run, opts)
            if not cfg.overwrite and is_fresh(folder, key):
                logger.info("evaluate: %s/%s is up to date, skipping", name, run)
                continue
            todo.append((run, opts, folder, key))
        reprompts: dict[str, Any] = {}  # one reprompt agent per kind, shared by the runs (and their batched calls)
        pooled = []
        for run, opts, folder, key in todo:
            loop_cfg = _loop_cfg(opts, cfg)
            if agent is None:
                agent = make_agent(spec, cfg)
            if opts["reprompt"] not in reprompts:
                reprompts[opts["reprompt"]] = make_reprompt(opts["reprompt"], cfg.device, cfg.batch_size)
            reprompt = reprompts[opts["reprompt"]]
            proto = protocol_of(run)
            if proto.loop_run is not None:
                pooled.append((run, opts, folder, key, proto.loop_run(run, opts, cfg, loop_cfg, reprompt)))
                continue
            t0 = time.perf_counter()
            records, extra_opts = proto.records(run, spec, agent, loop_cfg, reprompt, cfg)
            _check_answered(agent, spec, run)
            _finish_run(_take_outside(agent), folder, key, records, spec, name, run, {**opts, **extra_opts}, None,
                        time.perf_counter() - t0, {})
        # lockstep_pool: protocol (i), the starts and protocol (iii) advance in ONE lockstep pool, one batched call
        # per step and attempt for all of them (never mixed: each keeps its own validator, reprompting and records);
        # else each run is its own lockstep batch
        for group in ([pooled] if cfg.lockstep_pool else [[p] for p in pooled]) if pooled else []:
            t0 = time.perf_counter()
            results = run_closed_loops([p[4] for p in group], agent, seed=cfg.seed)
            _check_answered(agent, spec, "+".join(p[0] for p in group))
            outside = _take_outside(agent)
            wall = time.perf_counter() - t0
            pool = {"lockstep_pool": [p[0] for p in group]} if len(group) > 1 else {}
            for (run, opts, folder, key, lr), records in zip(group, results):
                plant = protocol_of(run).hrbc_plant
                hrbc = _hrbc_reference(lr.scenarios, list(lr.scenario_sets), cfg, plant(cfg) if plant else None)
                _finish_run(outside, folder, key, records, spec, name, run, opts, hrbc, wall, pool)
        if (cfg.reprompt_compare and "closed_loop" in protocols and spec != "hrbc"
                and (not cfg.reprompt_compare_controllers or name in cfg.reprompt_compare_controllers)):
            agent = _reprompt_compare(cfg, spec, name, out, agent)
    return out


def _take_outside(agent: Any) -> dict[str, int]:
    """The agent's count of decisions outside its trained spec range since the last call (the count starts anew)."""
    outside = dict(getattr(agent, "outside", {}))
    if hasattr(agent, "outside"):
        agent.outside.clear()
    return outside


def _loop_cfg(opts: dict[str, Any], cfg: EvalConfig) -> LoopConfig:
    return LoopConfig(n_max=opts.get("n_max", cfg.n_max), validator=opts["validator"], fallback=opts["fallback"],
                      retry_temperature=cfg.retry_temperature)


def _finish_run(outside: dict[str, Any], folder: Path, key: Any, records: list[dict[str, Any]], spec: str, name: str,
                run: str, opts: dict[str, Any], hrbc: Any, wall: float, extra: dict[str, Any]) -> None:
    """Save one run's records and summary (`outside`: the agent's count of decisions outside its spec range);
    print its headline."""
    if extra.get("lockstep_pool"):  # counted over the whole pool's states
        outside = {**outside, "counted_over": extra["lockstep_pool"]} if outside else outside
    summary = _save_run(folder, records, key, {"controller": spec, "name": name, "run": run, **opts,
                                               "wall_seconds": round(wall, 1), "hrbc": hrbc, **extra,
                                               "decisions_outside_spec_range": outside})
    head = summary.get("set:paper", summary)  # protocol (i) proper is the paper set
    msg = (f"evaluate: {name}/{run}{' (paper set)' if 'set:paper' in summary else ''}: Acc "
           f"{head['accuracy']:.4f} (first attempt {head['first_attempt_accuracy']:.4f}), reprompts/step "
           f"{head['avg_reprompts']:.3f}, format {head['format_consistency']:.4f}")
    for st in ("paper", "tclab"):
        if f"set:{st}" in summary and "in_range_rate" in summary[f"set:{st}"] and hrbc and st in hrbc:
            msg += (f", IRR {st} {summary[f'set:{st}']['in_range_rate']:.3f} "
                    f"(HRBC {hrbc[st]['in_range_rate']:.3f})")
    pool = extra.get("lockstep_pool")
    print(msg + (f" [{wall:.0f} s, in one lockstep pool with {'+'.join(p for p in pool if p != run)}]"
                 if pool and len(pool) > 1 else f" [{wall:.0f} s]"))


def _reprompt_compare(cfg: EvalConfig, spec: str, name: str, out: Path, agent: Any) -> Any:
    """Replay protocol (i)'s wrong first answers with every reprompt agent of cfg.reprompt_compare."""
    from datasets import load_from_disk

    from ..reprompting import compare_reprompters, failure_record, format_comparison, save_comparison

    folder = out / name / "reprompt_compare"
    cl = out / name / "closed_loop"
    manifest = cl / "manifest.json"
    key = {"controller": spec, "arms": cfg.reprompt_compare, "temperatures": cfg.reprompt_compare_temperatures,
           "n_max": cfg.n_max, "closed_loop": manifest.read_text() if manifest.is_file() else None}
    if not cfg.overwrite and is_fresh(folder, key):
        logger.info("evaluate: %s/reprompt_compare is up to date, skipping", name)
        return agent
    failures = [{**failure_record(r, r["attempts"][0]["completion"], r["attempts"][0]["agent_action"], "closed_loop"),
                 "episode": r["episode"], "step": r["step"], "scenario_set": r["scenario_set"]}
                for r in load_from_disk(str(cl / "records")).to_list()
                if r["attempts"][0]["agent_action"] != r["expert_action"]]
    if agent is None:
        agent = make_agent(spec, cfg)
    arms = {arm_name(s, cfg.reprompt_compare): make_reprompt(s, cfg.device, cfg.batch_size)
            for s in cfg.reprompt_compare}
    t0 = time.perf_counter()
    summary, records = compare_reprompters(agent, arms, failures, cfg.n_max, cfg.reprompt_compare_temperatures)
    _check_answered(agent, spec, "reprompt_compare")
    for r in records:
        f = failures[r["index"]]
        r.update(episode=f["episode"], step=f["step"], scenario_set=f["scenario_set"])
    summary.update(controller=spec, wall_seconds=round(time.perf_counter() - t0, 1), n_failures=len(failures))
    save_comparison(folder, summary, records, key)
    print(f"evaluate: {name}/reprompt_compare on {len(failures)} wrong first answers of protocol (i): "
          + (format_comparison(summary) if failures else "none to replay"))
    return agent
