"""Agents (docs/method.md §5) and their generation backends.

Backends turn chat prompts into completions, batched:
- `TransformersBackend`: a local model (greedy or sampled), left-padded batches with KV cache.
- `OpenAIBackend`: any OpenAI-compatible endpoint (GPT-4o, DeepSeek-V3, a vLLM server).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .text import INVALID_ACTION

logger = logging.getLogger(__name__)


@dataclass
class Generation:
    text: str
    tokens: int  # completion tokens
    latency_s: float  # wall time of the call that produced it (the whole batch, for batched backends)


class TransformersBackend:
    def __init__(self, model: Any, tokenizer: Any, max_new_tokens: int = 160, batch_size: int = 256,
                 do_sample: bool = False, temperature: float = 1.0, top_p: float = 1.0,
                 min_new_tokens: int | None = None, growing_cache: bool | None = None,
                 drop_finished: bool = True) -> None:
        """`min_new_tokens`: generate at least this many tokens (benchmarks force a decision's length with
        min_new_tokens = max_new_tokens; None: stop at the end-of-turn token). `growing_cache`: decode with
        `rulealign.kvcache.GrowingCache` (the KV cache written in place, not concatenated per token: the same
        completions, 1.6-2x faster batched generate on CPU); None: on CPU only. `drop_finished`: greedy calls
        decode with `rulealign.decoding.greedy_generate`, which takes the rows that have answered out of the batch
        (the same tokens as `generate`); sampled calls and forced lengths always use `generate`."""
        self.growing_cache, self.drop_finished = growing_cache, drop_finished
        self.model, self.tok = model, tokenizer
        self.max_new_tokens, self.batch_size, self.min_new_tokens = max_new_tokens, batch_size, min_new_tokens
        self.do_sample, self.temperature, self.top_p = do_sample, temperature, top_p
        self.tok.padding_side = "left"
        eos = {self.tok.eos_token_id}
        gen_eos = getattr(getattr(model, "generation_config", None), "eos_token_id", None)
        if gen_eos is not None:
            eos |= set(gen_eos if isinstance(gen_eos, (list, tuple)) else [gen_eos])
        im_end = self.tok.convert_tokens_to_ids("<|im_end|>")
        if isinstance(im_end, int) and im_end >= 0 and im_end != self.tok.unk_token_id:
            eos.add(im_end)
        self.eos_ids = sorted(i for i in eos if i is not None)
        self.name = getattr(getattr(model, "config", None), "_name_or_path", "local")

    @classmethod
    def from_path(cls, path: str, device: str | None = None, **kw: Any) -> TransformersBackend:
        from .models import load_for_inference

        model, tok = load_for_inference(path, device)
        backend = cls(model, tok, **kw)
        backend.path = path
        return backend

    def generate(self, prompts: Sequence[list[dict[str, str]]], do_sample: bool | None = None,
                 seed: int | None = None) -> list[Generation]:
        import torch

        do_sample = self.do_sample if do_sample is None else do_sample
        if seed is not None:
            torch.manual_seed(seed)
        out: list[Generation] = []
        device = next(self.model.parameters()).device
        for start in range(0, len(prompts), self.batch_size):
            chunk = prompts[start:start + self.batch_size]
            texts = [self.tok.apply_chat_template(p, tokenize=False, add_generation_prompt=True) for p in chunk]
            enc = self.tok(texts, return_tensors="pt", padding=True, add_special_tokens=False).to(device)
            extra = {}
            if self.growing_cache or (self.growing_cache is None and device.type == "cpu"):
                from .kvcache import growing_cache

                extra["cache"] = growing_cache(self.max_new_tokens + 1)
            t0 = time.perf_counter()
            if self.drop_finished and not do_sample and not self.min_new_tokens:
                from .decoding import greedy_generate

                rows = greedy_generate(self.model, enc["input_ids"], enc["attention_mask"], self.max_new_tokens,
                                       self.eos_ids, cache=extra.get("cache"))
            else:
                with torch.no_grad():
                    gen = self.model.generate(
                        **enc, **extra, max_new_tokens=self.max_new_tokens, min_new_tokens=self.min_new_tokens,
                        do_sample=do_sample, temperature=self.temperature if do_sample else None,
                        top_p=self.top_p if do_sample else None, top_k=None, eos_token_id=self.eos_ids,
                        pad_token_id=self.tok.pad_token_id,
                    )
                rows = gen[:, enc["input_ids"].shape[1]:].tolist()
            if device.type == "cuda":
                torch.cuda.synchronize()
            dt = time.perf_counter() - t0
            for ids in rows:
                floor = self.min_new_tokens or 0  # no end-of-turn is generated before min_new_tokens
                n = next((i + 1 for i, t in enumerate(ids) if t in self.eos_ids and i + 1 > floor), len(ids))
                out.append(Generation(self.tok.decode(ids[:n], skip_special_tokens=True), n, dt))
        return out


@dataclass
class Decision:
    completion: str
    action: int | None
    tokens: int
    latency_s: float  # wall time of the generate call that produced it (the whole batch)
    cached: bool = False  # answered from the agent's greedy decision cache (latency_s: the producing call's)


class ActionAgent:
    """LM(state prompt [+ hint]) -> completion -> action."""

    def __init__(self, backend: Any, prompt_style: str = "compact", spec_range: Any = None,
                 strict: bool = False, decision_cache: bool = False, table: Any = None) -> None:
        """`spec_range`: the range the model was trained on (default: the checkpoint's spec_range.json, if any).
        States outside it are counted and warned about once; `strict` makes them an error.

        `decision_cache`: greedy decoding is a function of the prompt, so a greedy, hint-free call answers a prompt
        it has answered before from a cache instead of generating again (closed loops revisit the same states
        thousands of times). The cached Decision keeps the latency of the call that computed it and says
        `cached=True`. Sampled calls and calls with hints always generate."""
        from .ruletable import default_table

        self.backend, self.prompt_style, self.strict = backend, prompt_style, strict
        self.table = table or default_table()  # the rule table whose prompts it reads and whose answers it writes
        self.cache: dict[str, Decision] | None = {} if decision_cache else None
        if spec_range is None and getattr(backend, "path", None):
            from .spec import read_spec_range

            spec_range = read_spec_range(backend.path)
        self.spec_range = spec_range
        self.outside: dict[str, int] = {}
        self._warned = False

    def check_range(self, rows: Sequence[dict[str, Any]]) -> dict[str, int]:
        """Count the rows outside the trained spec range (warn once; raise when strict)."""
        if self.spec_range is None or not rows:
            return {}
        v = self.spec_range.violations(rows)
        if not v:
            return v
        for k, c in v.items():
            self.outside[k] = self.outside.get(k, 0) + c
        detail = ", ".join(f"{k} {c}" for k, c in v.items() if k != "rows")
        msg = (f"{v['rows']} of {len(rows)} states lie outside the spec range this model was trained on "
               f"({self.spec_range.describe()}); outside, by field: {detail}")
        if self.strict:
            raise ValueError(msg + " (strict: pass strict=false to answer them anyway)")
        if not self._warned:
            logger.warning("%s; its answers there are not covered by training (further cases are counted in "
                           "agent.outside)", msg)
            self._warned = True
        return v

    def prompts(self, rows: Sequence[dict[str, Any]], hints: Sequence[str | None] | None = None):
        from .ruletable.rows import prompt_of

        hints = hints if hints is not None else [None] * len(rows)
        return [prompt_of(self.table, r, self.prompt_style, h) for r, h in zip(rows, hints)]

    def act(self, rows: Sequence[dict[str, Any]], hints: Sequence[str | None] | None = None,
            do_sample: bool | None = None, seed: int | None = None) -> list[Decision]:
        plain = hints is None or not any(hints)
        if plain:  # retries with hints re-ask the same states: count them once
            self.check_range(rows)
        prompts = self.prompts(rows, hints)
        sample = getattr(self.backend, "do_sample", False) if do_sample is None else do_sample
        if self.cache is None or not plain or sample:
            return self._generate(rows, prompts, do_sample, seed)
        keys = [json.dumps(p, sort_keys=True) for p in prompts]
        todo: dict[str, int] = {}
        for i, k in enumerate(keys):
            if k not in self.cache and k not in todo:
                todo[k] = i
        if todo:
            idx = list(todo.values())
            for k, d in zip(todo, self._generate([rows[i] for i in idx], [prompts[i] for i in idx], False, seed)):
                self.cache[k] = d
        fresh = set(todo)
        out = []
        for k in keys:
            d = self.cache[k]
            out.append(d if k in fresh else replace(d, cached=True))
            fresh.discard(k)  # a prompt twice in one call: the second is answered from the first
        return out

    def _generate(self, rows, prompts, do_sample, seed) -> list[Decision]:
        from .ruletable.rows import unit_of
        from .ruletable.text import parse_completion

        gens = self.backend.generate(prompts, do_sample=do_sample, seed=seed)
        return [Decision(g.text, parse_completion(self.table, g.text, unit_of(self.table, r)).action, g.tokens,
                         g.latency_s) for g, r in zip(gens, rows)]


def greedy_accuracy(agent: ActionAgent, rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Accuracy (overall, per rule id), format rate, and the decisions."""
    return score_decisions(rows, agent.act(rows, do_sample=False), getattr(agent, "table", None))


def score_decisions(rows: Sequence[dict[str, Any]], dec: Sequence[Decision], table: Any = None) -> dict[str, Any]:
    """Accuracy (overall, per rule id), format rate and mean tokens of decisions on labelled rows."""
    from .ruletable import default_table

    RULES = (table or default_table()).rule_names
    pred = np.array([INVALID_ACTION if d.action is None else d.action for d in dec])
    truth = np.array([r["expert_action"] for r in rows])
    rules = np.array([r["rule"] for r in rows])
    ok = pred == truth
    per_rule = {r: float(ok[rules == r].mean()) for r in RULES if (rules == r).any()}
    return {"accuracy": float(ok.mean()), "n": len(rows), "format_rate": float((pred != INVALID_ACTION).mean()),
            "per_rule": per_rule, "errors": int((~ok).sum()),
            "mean_tokens": float(np.mean([d.tokens for d in dec])), "decisions": dec}


class OpenAIBackend:
    """An OpenAI-compatible chat endpoint (GPT-4o, DeepSeek-V3, a vLLM server); requests run concurrently
    and each completion's latency is its own request's wall time."""

    def __init__(self, model: str, base_url: str | None = None, api_key_env: str = "OPENAI_API_KEY",
                 max_concurrency: int = 16, timeout_s: float = 120.0, max_retries: int = 3,
                 max_tokens: int = 1024, temperature: float = 0.0, client: Any = None) -> None:
        import os

        self.model, self.max_concurrency, self.max_tokens = model, max_concurrency, max_tokens
        self.temperature = temperature
        self.name = f"openai:{model}"
        if client is None:
            from openai import OpenAI

            key = os.environ.get(api_key_env)
            if not key:
                raise RuntimeError(f"OpenAIBackend: set the environment variable {api_key_env} (api_key_env)")
            client = OpenAI(base_url=base_url, api_key=key, timeout=timeout_s, max_retries=max_retries)
        self.client = client
        self.failures: list[str] = []  # requests that got no answer (outage, auth error), read by the callers

    def _one(self, messages: list[dict[str, str]], do_sample: bool) -> Generation:
        t0 = time.perf_counter()
        try:
            resp = self.client.chat.completions.create(model=self.model, messages=messages,
                                                       max_tokens=self.max_tokens,
                                                       temperature=self.temperature if not do_sample else 0.7)
            text = resp.choices[0].message.content or ""
            tokens = int(getattr(getattr(resp, "usage", None), "completion_tokens", 0) or 0)
        except Exception as e:  # noqa: BLE001  (a failed request is an invalid answer here; callers read failures)
            logger.warning("OpenAIBackend: request failed: %s", type(e).__name__)
            self.failures.append(f"{type(e).__name__}: {str(e)[:200]}")
            text, tokens = "", 0
        return Generation(text, tokens, time.perf_counter() - t0)

    def generate(self, prompts, do_sample: bool | None = None, seed: int | None = None) -> list[Generation]:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(self.max_concurrency) as pool:
            return list(pool.map(lambda p: self._one(p, bool(do_sample)), prompts))


class VLLMBackend:
    """vLLM in-process (the `vllm` extra, GPUs): `LLM.chat` over a batch of prompts."""

    def __init__(self, model: str, max_new_tokens: int = 512, temperature: float = 1.0,
                 gpu_memory_utilization: float = 0.8, **llm_kwargs: Any) -> None:
        try:
            from vllm import LLM, SamplingParams
        except ImportError as e:  # pragma: no cover - GPU machines only
            raise ImportError("VLLMBackend needs the vllm extra: pip install -e '.[vllm]'") from e
        self._SamplingParams = SamplingParams
        self.llm = LLM(model=model, gpu_memory_utilization=gpu_memory_utilization, **llm_kwargs)
        self.max_new_tokens, self.temperature = max_new_tokens, temperature
        self.name = f"vllm:{model}"

    def generate(self, prompts, do_sample: bool | None = None, seed: int | None = None) -> list[Generation]:
        params = self._SamplingParams(max_tokens=self.max_new_tokens, seed=seed,
                                      temperature=self.temperature if do_sample else 0.0)
        t0 = time.perf_counter()
        outs = self.llm.chat(list(prompts), params, use_tqdm=False)
        dt = time.perf_counter() - t0
        return [Generation(o.outputs[0].text, len(o.outputs[0].token_ids), dt) for o in outs]


class ControllerError(RuntimeError):
    """A controller that could not answer (an outage, an auth error): its run is a failure, not a result."""


def take_failures(agent: Any) -> list[str]:
    """The requests an API controller could not get answered since the last call (the list starts anew); [] for
    agents that make no requests."""
    failures = getattr(getattr(agent, "backend", None), "failures", None)
    if not failures:
        return []
    out = list(failures)
    failures.clear()
    return out
