"""Action agents by name (`rulealign eval --controllers`, `rulealign control --model`): 'hrbc', a local checkpoint
path, 'vllm:<path>' (vLLM in-process) or 'openai:<model>' (an OpenAI-compatible endpoint)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any


def make_agent(spec: str, *, device: str | None = None, max_new_tokens: int = 160, batch_size: int = 256,
               prompt_style: str = "compact", api_prompt_style: str = "full", api_base_url: str | None = None,
               api_key_env: str = "OPENAI_API_KEY", strict_spec_range: bool = False, decision_cache: bool = True,
               field_name: str = "controllers entry", api_timeout_s: float | None = None,
               api_max_retries: int | None = None, table: Any = None) -> Any:
    """`table`: the rule table the agent reads and answers in (None: the default table)."""
    from .agents import ActionAgent, OpenAIBackend, TransformersBackend
    from .loop import RuleActionAgent

    if spec == "hrbc":
        return RuleActionAgent()
    if spec.startswith("openai:"):
        kw = {k: v for k, v in (("timeout_s", api_timeout_s), ("max_retries", api_max_retries)) if v is not None}
        return ActionAgent(OpenAIBackend(spec.split(":", 1)[1], api_base_url, api_key_env, **kw), api_prompt_style,
                           table=table)
    if spec.startswith("vllm:"):
        from .agents import VLLMBackend

        return ActionAgent(VLLMBackend(spec.split(":", 1)[1], max_new_tokens), prompt_style,
                           decision_cache=decision_cache, table=table)
    if not Path(spec).exists():
        raise FileNotFoundError(f"{field_name} {spec!r}: no such checkpoint (or use 'hrbc' / 'openai:<model>' / "
                                "'vllm:<path>')")
    return ActionAgent(TransformersBackend.from_path(spec, device, max_new_tokens=max_new_tokens,
                                                     batch_size=batch_size), prompt_style,
                       strict=strict_spec_range, decision_cache=decision_cache, table=table)


def controller_name(spec: str) -> str:
    if spec == "hrbc":
        return "hrbc"
    if spec.startswith(("openai:", "vllm:")):
        kind, rest = spec.split(":", 1)
        return f"{kind}-" + re.sub(r"[^A-Za-z0-9._-]", "_", Path(rest).name if kind == "vllm" else rest)
    return re.sub(r"[^A-Za-z0-9._-]", "_", Path(spec).name or "model")


def controller_names(controllers: list[str]) -> dict[str, str]:
    """Each controller's output folder name: its folder's name, or, where two controllers' folders share a name
    (a/grpo, b/grpo), the parent's name before it (a-grpo, b-grpo), so no run replaces another's records."""
    specs = list(dict.fromkeys(c.partition("@")[0] for c in controllers))
    names = {s: controller_name(s) for s in specs}
    for n in {n for n in names.values() if list(names.values()).count(n) > 1}:
        for s in [s for s in specs if names[s] == n]:
            parent = re.sub(r"[^A-Za-z0-9._-]", "_", Path(s.split(":", 1)[-1]).resolve().parent.name)
            names[s] = f"{parent}-{n}"
    dup = sorted({n for n in names.values() if list(names.values()).count(n) > 1})
    if dup:
        raise ValueError(f"controllers: two controllers would write to the same folder {dup[0]!r}; allowed: "
                         "controllers whose folder names (or parent-folder names) differ")
    return names
