"""A random-weight two-layer Qwen2 for decoding tests (no training, built in milliseconds)."""

from __future__ import annotations


def random_qwen(vocab_size: int, seed: int = 0):
    import torch
    from transformers import AutoModelForCausalLM, Qwen2Config

    torch.manual_seed(seed)
    cfg = Qwen2Config(vocab_size=vocab_size, hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                      num_attention_heads=2, num_key_value_heads=1, max_position_embeddings=128, pad_token_id=0,
                      eos_token_id=1)
    return AutoModelForCausalLM.from_config(cfg).eval()
