"""A KV cache for `generate` that writes in place instead of concatenating.

transformers' `DynamicCache` grows every layer's keys and values with `torch.cat` at each new token, so a
decision of n tokens copies the whole cache n times: on this CPU that copy was 56 % of a batched generate of
the tiny model (512 prompts, torch profiler). `GrowingCache` keeps each layer in a buffer with room for
`reserve` more tokens, writes each new token into it and hands attention a view of the filled part, the same
values `DynamicCache` would hand it. It grows (doubling) if it ever runs out, and re-adopts its tensors after
anything that replaces them (crop, batch selection, beam reordering), so it behaves as a `DynamicCache`.
"""

from __future__ import annotations

from typing import Any

_CLASSES: dict[str, Any] = {}


def _classes() -> tuple[type, type]:
    if _CLASSES:
        return _CLASSES["layer"], _CLASSES["cache"]
    from transformers.cache_utils import Cache, DynamicCache, DynamicLayer

    class GrowingLayer(DynamicLayer):
        def __init__(self, reserve: int = 256, **kwargs: Any) -> None:
            super().__init__(**kwargs)
            self.reserve = int(reserve)
            self._kbuf = self._vbuf = None
            self._n = 0

        def _owns(self) -> bool:
            return (self._kbuf is not None and self.keys is not None and self.keys.dim() == 4
                    and self.keys.data_ptr() == self._kbuf.data_ptr() and self.keys.shape[-2] == self._n
                    and self.keys.shape[0] == self._kbuf.shape[0])

        def update(self, key_states, value_states, *args, **kwargs):
            if not self.is_initialized:
                self.lazy_initialization(key_states, value_states)
            new = key_states.shape[-2]
            if not self._owns():  # fresh, or the tensors were replaced (crop, batch selection, reordering)
                old_k = self.keys if self.keys is not None and self.keys.numel() else None
                old_v = self.values if old_k is not None else None
                self._n = 0 if old_k is None else old_k.shape[-2]
                self._alloc(key_states, value_states, self._n + new + self.reserve, old_k, old_v)
            elif self._n + new > self._kbuf.shape[-2]:
                self._alloc(key_states, value_states, 2 * (self._n + new), self._kbuf[:, :, :self._n],
                            self._vbuf[:, :, :self._n])
            end = self._n + new
            self._kbuf[:, :, self._n:end] = key_states
            self._vbuf[:, :, self._n:end] = value_states
            self._n = end
            self.keys, self.values = self._kbuf[:, :, :end], self._vbuf[:, :, :end]
            return self.keys, self.values

        def _alloc(self, k, v, cap, old_k, old_v) -> None:
            b, h, _, d = k.shape
            kbuf = k.new_empty(b, h, cap, d)
            vbuf = v.new_empty(b, h, cap, v.shape[-1])
            if old_k is not None:
                kbuf[:, :, :old_k.shape[-2]] = old_k
                vbuf[:, :, :old_v.shape[-2]] = old_v
            self._kbuf, self._vbuf = kbuf, vbuf

        def reset(self) -> None:
            self._kbuf = self._vbuf = None
            self._n = 0
            super().reset()

    class GrowingCache(DynamicCache):
        def __init__(self, reserve: int = 256) -> None:
            Cache.__init__(self, layer_class_to_replicate=lambda: GrowingLayer(reserve))

    _CLASSES.update(layer=GrowingLayer, cache=GrowingCache)
    return GrowingLayer, GrowingCache


def growing_cache(reserve: int) -> Any:
    """A fresh cache with room for `reserve` tokens past the prompt (e.g. max_new_tokens) before it grows."""
    return _classes()[1](reserve)
