"""The evaluation protocols (docs/method.md §7), each one small unit: the runs it adds for a controller, their
scenarios and plant (closed loops) or their fixed states (static runs). The eval stage lists them in `REGISTRY`
and runs them; records, summaries and the HRBC reference are the stage's, the same for every protocol.

A closed-loop protocol gives `loop_run(run, opts, cfg, loop_cfg, reprompt) -> LoopRun` (and `hrbc_plant(cfg)`, the
plant of its HRBC reference when it is not the thermal zone); a static one gives `records(run, spec, agent,
loop_cfg, reprompt, cfg) -> (records, extra options)`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from . import benchmark, closed_loop, generalization, remap, tclab


@dataclass(frozen=True)
class Protocol:
    name: str
    runs: Callable[[Any, str], list[tuple[str, dict[str, Any]]]]  # (cfg, controller) -> [(run, options)]
    loop_run: Callable[..., Any] | None = None  # closed-loop runs
    records: Callable[..., tuple[list[dict[str, Any]], dict[str, Any]]] | None = None  # static runs
    hrbc_plant: Callable[[Any], Any] | None = None  # its HRBC reference's plant (None: the thermal zone)
    data_files: Callable[[Any], list[Any]] | None = None  # the data files its runs read (their content is in the key)


# in the order their runs are made (a controller's closed loops share one lockstep pool in this order)
REGISTRY: dict[str, Protocol] = {p.name: p for p in (
    Protocol("closed_loop", closed_loop.runs, loop_run=closed_loop.loop_run),
    Protocol("benchmark", benchmark.runs, records=benchmark.records, data_files=benchmark.data_files),
    Protocol("tclab", tclab.runs, loop_run=tclab.loop_run, hrbc_plant=tclab.plant),
    Protocol("generalization", generalization.runs, records=generalization.records,
             data_files=generalization.data_files),
    Protocol("remap", remap.runs, loop_run=remap.loop_run),
)}
# the protocols' names as the config lists them
PROTOCOLS = ("closed_loop", "benchmark", "remap", "generalization", "tclab")
assert set(PROTOCOLS) == set(REGISTRY)


def protocol_of(run: str) -> Protocol:
    """The protocol a run belongs to (closed_loop: also `starts`; remap: `remap_<validator>`; benchmark: also
    `benchmark_batch1`)."""
    for name, p in REGISTRY.items():
        if run == name or run.startswith(f"{name}_") or (name == "closed_loop" and run == "starts"):
            return p
    raise KeyError(f"run {run!r} belongs to no protocol; allowed: {list(REGISTRY)}")

