"""The OpenAI-compatible API teacher (DeepSeek-R1, a vLLM or Ollama server): reasoning traces and "Wait..."
hints, with bounded concurrency, timeouts, retries with backoff and an append-only on-disk cache keyed by request
(docs/method.md §5)."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .ruletable.rows import prompt_of

logger = logging.getLogger(__name__)


AUDITOR_SYSTEM = (
    "You are a Logic Auditor for a rule-based thermal controller. You see a state, the rules in priority "
    "order, and an action agent's wrong reasoning and answer. Write ONE short corrective hint that starts "
    "with 'Wait...', points at the boundary or rule the agent overlooked, and never states the correct "
    "action or says what the answer is."
)


API_TRACE_STYLES = ("model", "brief")


def brief_instruction(table: Any = None) -> str:
    """What a `brief` trace is, with two worked lines of the table's own (the rule teacher's `brief` style): a rule
    that fires on a reading, and the closing rules over the previous action."""
    import numpy as np

    from .ruletable import default_table
    from .ruletable.sample import sample_states
    from .ruletable.text import prev_tail, reasoning_lines

    table = table or default_table()
    s = sample_states(table, 2000, np.random.default_rng(0), rule_fraction=1.0)
    tail = prev_tail(table)

    def example(pick: Any) -> str:
        i = int(np.flatnonzero(pick)[0])
        return reasoning_lines(table, {k: int(v[i]) for k, v in s.items()}, None, "brief")[0][0]

    heads = " ".join(f"{q.short}=<{q.short}>" for q in table.readings)
    text = (f"\nInside <think> </think> write one line only: {heads}: then each threshold in rule order with its "
            f"comparison and yes/no, stopping at the rule that decides, e.g. `{example(s['rule'] == tail - 1)}`")
    if tail < len(table.rules) - 1:
        text += f" (when only the rules over the previous action are left: `{example(s['rule'] == tail)}`)"
    return text + "."


@dataclass
class APITeacherConfig:
    base_url: str = field(default="https://api.deepseek.com", metadata={"help": "OpenAI-compatible endpoint."})
    model: str = field(default="deepseek-reasoner", metadata={"help": "Model name at the endpoint."})
    api_key_env: str = field(default="DEEPSEEK_API_KEY", metadata={"help": "Env var holding the API key."})
    max_concurrency: int = field(default=8, metadata={"help": "Requests in flight at once."})
    timeout_s: float = field(default=120.0, metadata={"help": "Per-request timeout."})
    max_retries: int = field(default=5, metadata={"help": "Retries per request (exponential backoff)."})
    backoff_s: float = field(default=1.0, metadata={"help": "First backoff; doubles each retry."})
    temperature: float = field(default=0.6, metadata={"help": "Sampling temperature."})
    max_tokens: int = field(default=2048, metadata={"help": "Completion budget per request."})
    cache: str = field(default="runs/teacher_cache.jsonl", metadata={"help": "Append-only request cache."})
    trace_style: str = field(default="model", metadata={
        "help": "'model': the teacher reasons its own way (a reasoning model's chain of thought becomes the <think> "
                "part: long); 'brief': the teacher is told to write the `brief` format inside <think> (about 47 "
                "Qwen2.5 tokens a decision) and a reasoning model's separate chain of thought is dropped."})

    def __post_init__(self) -> None:
        if self.trace_style not in API_TRACE_STYLES:
            raise ValueError(f"trace_style={self.trace_style!r}; allowed: {list(API_TRACE_STYLES)}")
        if self.max_concurrency < 1 or self.max_retries < 0 or self.timeout_s <= 0:
            raise ValueError(f"APITeacherConfig: max_concurrency={self.max_concurrency} (>= 1), max_retries="
                             f"{self.max_retries} (>= 0), timeout_s={self.timeout_s} (> 0)")


class TeacherError(RuntimeError):
    """The teacher cannot answer (authentication refused, or fewer answers than asked)."""


class RequestCache:
    """Append-only JSONL cache: one line per finished request, keyed by the hash of the request body.

    A line is written (and flushed, fsync'd) as soon as its answer arrives, so a killed run loses at
    most the requests in flight. A torn last line (a kill mid-write) is cut off on open, so the next
    record starts on a line of its own.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._data: dict[str, Any] = {}
        if self.path.exists():
            raw = self.path.read_bytes()
            if raw and not raw.endswith(b"\n"):  # torn tail: keep every complete line, drop the partial one
                keep = raw[: raw.rfind(b"\n") + 1]
                with open(self.path, "r+b") as f:
                    f.truncate(len(keep))
                logger.warning("RequestCache: %s ended in a partial line (an interrupted write); removed it",
                               self.path)
            for line in self.path.read_text().splitlines():
                try:
                    rec = json.loads(line)
                    self._data[rec["key"]] = rec["response"]
                except (json.JSONDecodeError, KeyError, TypeError):
                    continue

    @staticmethod
    def key(request: dict[str, Any]) -> str:
        return hashlib.sha256(json.dumps(request, sort_keys=True).encode()).hexdigest()

    def get(self, key: str) -> Any:
        return self._data.get(key)

    def __contains__(self, key: str) -> bool:
        return key in self._data

    def __len__(self) -> int:
        return len(self._data)

    def put(self, key: str, response: Any) -> None:
        with self._lock:
            self._data[key] = response
            with open(self.path, "a") as f:
                f.write(json.dumps({"key": key, "response": response}) + "\n")
                f.flush()
                os.fsync(f.fileno())


class APITeacher:
    """A teacher behind an OpenAI-compatible chat endpoint. The API key is read from the environment
    variable the config names and is never logged or cached."""

    name = "api"

    def __init__(self, cfg: APITeacherConfig, client: Any = None, table: Any = None) -> None:
        from .ruletable import default_table

        self.cfg = cfg
        self.table = table or default_table()  # the rule table whose prompts it is asked in
        self.brief = brief_instruction(self.table) if cfg.trace_style == "brief" else ""
        self.cache = RequestCache(cfg.cache)
        if client is None:
            from openai import OpenAI

            key = os.environ.get(cfg.api_key_env)
            if not key:
                raise RuntimeError(f"APITeacher: set the environment variable {cfg.api_key_env} to the API key "
                                   f"for {cfg.base_url} (api_key_env names it)")
            client = OpenAI(base_url=cfg.base_url, api_key=key, timeout=cfg.timeout_s, max_retries=0)
        self.client = client
        self.requests_sent = 0
        self._refused: TeacherError | None = None  # set on 401/403: nothing more is sent

    def _request(self, messages: list[dict[str, str]]) -> dict[str, Any]:
        return {"model": self.cfg.model, "messages": messages, "temperature": self.cfg.temperature,
                "max_tokens": self.cfg.max_tokens}

    def _call(self, request: dict[str, Any]) -> dict[str, str] | None:
        key = RequestCache.key(request)
        if key in self.cache:
            return self.cache.get(key)
        if self._refused is not None:
            raise self._refused
        delay = self.cfg.backoff_s
        for attempt in range(self.cfg.max_retries + 1):
            try:
                self.requests_sent += 1
                resp = self.client.chat.completions.create(**request)
                msg = resp.choices[0].message
                out = {"content": msg.content or "", "reasoning": getattr(msg, "reasoning_content", None) or ""}
                if not out["content"].strip():
                    raise ValueError("empty answer (null content)")  # never cached: a rerun asks again
                self.cache.put(key, out)
                return out
            except Exception as e:  # noqa: BLE001  (network errors, rate limits, 5xx, bad bodies: retried)
                status = getattr(e, "status_code", None) or getattr(getattr(e, "response", None), "status_code", None)
                if status in (401, 403):  # a wrong key or no access: retrying cannot help
                    self._refused = TeacherError(
                        f"APITeacher: {self.cfg.base_url} refused the request (HTTP {status}); check the key in "
                        f"${self.cfg.api_key_env} and access to model {self.cfg.model!r}")
                    raise self._refused from None
                if attempt == self.cfg.max_retries:
                    logger.warning("APITeacher: request failed after %d tries: %s", attempt + 1, type(e).__name__)
                    return None
                time.sleep(delay)
                delay *= 2
        return None

    def _map(self, requests: list[dict[str, Any]]) -> list[dict[str, str] | None]:
        """Each distinct request is sent at most once (identical states share one answer)."""
        from tqdm.auto import tqdm

        keys = [RequestCache.key(r) for r in requests]
        unique = dict(zip(keys, requests))
        with ThreadPoolExecutor(self.cfg.max_concurrency) as pool:
            answers = list(tqdm(pool.map(self._call, unique.values()), total=len(unique),
                                desc=f"teacher {self.cfg.model}", disable=len(unique) < 50))
        by_key = dict(zip(unique, answers))
        return [by_key[k] for k in keys]

    def traces(self, rows: Sequence[dict[str, Any]], seed: int = 0) -> list[str | None]:
        reqs = []
        for r in rows:
            msgs = prompt_of(self.table, r, "full")
            if self.cfg.trace_style == "brief":
                msgs[0] = {**msgs[0], "content": msgs[0]["content"] + self.brief}
            reqs.append(self._request(msgs))
        out = []
        for r in self._map(reqs):
            if r is None:
                out.append(None)
                continue
            content, reasoning = r["content"].strip(), r["reasoning"].strip()
            if self.cfg.trace_style == "brief":
                reasoning = ""  # the brief line inside the answer is the trace; the model's own thinking is not
            if reasoning and "<think>" not in content:  # reasoning models return the chain of thought apart
                content = f"<think>\n{reasoning}\n</think>\n{content}"
            out.append(content)
        return out

    def hints(self, failures: Sequence[dict[str, Any]], seed: int = 0) -> list[str | None]:
        reqs = []
        for f in failures:
            state = prompt_of(self.table, f, "full")
            user = (f"{state[0]['content']}\n\n{state[1]['content']}\n\nAgent's completion:\n{f.get('completion', '')}"
                    f"\n\nWrite the hint.")
            reqs.append(self._request([{"role": "system", "content": AUDITOR_SYSTEM},
                                       {"role": "user", "content": user}]))
        out = []
        for r in self._map(reqs):
            h = (r or {}).get("content", "").strip() if r else None
            out.append(h or None)
        return out
