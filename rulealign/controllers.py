"""Action agents by name (`rulealign eval --controllers`, `rulealign control --model`): 'hrbc', a local checkpoint
path, 'vllm:<path>' (vLLM in-process) or 'openai:<model>' (an OpenAI-compatible endpoint)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def make_agent(spec: str, *, device: str | None = None, max_new_tokens: int = 160, batch_size: int = 256,
               prompt_style: str = "compact", api_prompt_style: str = "full", api_base_url: str | None = None,
               api_key_env: str = "OPENAI_API_KEY", strict_spec_range: bool = False, decision_cache: bool = True,
               field_name: str = "controllers entry", api_timeout_s: float | None = None,
               api_max_retries: int | None = None) -> Any:
    from .agents import ActionAgent, OpenAIBackend, TransformersBackend
    from .loop import RuleActionAgent

    if spec == "hrbc":
        return RuleActionAgent()
    if spec.startswith("openai:"):
        kw = {k: v for k, v in (("timeout_s", api_timeout_s), ("max_retries", api_max_retries)) if v is not None}
        return ActionAgent(OpenAIBackend(spec.split(":", 1)[1], api_base_url, api_key_env, **kw), api_prompt_style)
    if spec.startswith("vllm:"):
        from .agents import VLLMBackend

        return ActionAgent(VLLMBackend(spec.split(":", 1)[1], max_new_tokens), prompt_style,
                           decision_cache=decision_cache)
    if not Path(spec).exists():
        raise FileNotFoundError(f"{field_name} {spec!r}: no such checkpoint (or use 'hrbc' / 'openai:<model>' / "
                                "'vllm:<path>')")
    return ActionAgent(TransformersBackend.from_path(spec, device, max_new_tokens=max_new_tokens,
                                                     batch_size=batch_size), prompt_style,
                       strict=strict_spec_range, decision_cache=decision_cache)
