"""Protocol (ii): a fixed set of 1,500 states (`data/benchmark`, the `benchmark` stream), the same for every model,
API models included; and the first `latency_states` of them decided one at a time (batch 1, the paper's mode), for
the latency a deployed agent sees."""

from __future__ import annotations

from typing import Any

from ..loop import run_static
from ..states import benchmark_rows
from .common import common_options


def runs(cfg: Any, spec: str) -> list[tuple[str, dict[str, Any]]]:
    out = [("benchmark", common_options(cfg))]
    if cfg.latency_states and spec != "hrbc":
        out.append(("benchmark_batch1", common_options(cfg)))
    return out


def data_files(cfg: Any) -> list[Any]:
    from ..data import eval_set_file

    return [] if cfg.benchmark_set == "generate" else [eval_set_file(cfg.benchmark_set)]


def states(cfg: Any) -> list[dict[str, Any]]:
    if cfg.benchmark_set == "generate":
        return benchmark_rows(cfg.benchmark_states, cfg.seed, cfg.band, cfg.safety_margin)
    from ..data import load_eval_set

    return load_eval_set(cfg.benchmark_set)[: cfg.benchmark_states]


def records(run: str, spec: str, agent: Any, loop_cfg: Any, reprompt: Any, cfg: Any,
            ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    rows = states(cfg)
    if run != "benchmark_batch1":
        return run_static(rows, agent, loop_cfg, reprompt, protocol=run, seed=cfg.seed), {}
    cache, agent.cache = getattr(agent, "cache", None), None  # every decision generated
    try:
        return run_static(rows[: cfg.latency_states], agent, loop_cfg, reprompt, protocol="benchmark",
                          seed=cfg.seed, batch=1), {}
    finally:
        agent.cache = cache
