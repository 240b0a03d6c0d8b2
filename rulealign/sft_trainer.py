"""The SFT trainer of the SFT and reprompt stages: trl's SFTTrainer, with the plain NLL from the model's own
logits on CPU."""

from __future__ import annotations

import functools
from typing import Any


def sft_trainer(**kwargs: Any) -> Any:
    """trl's SFTTrainer; on CPU, with the plain NLL loss, its subclass `LogitsLossSFTTrainer` (the same loss and
    metrics from the model's logits). trl's fused LM head (chunked log-probs, no full logits) saves GPU memory on a
    large vocabulary, but off Triton it scores every position, prompt tokens included, in Python-level chunks: a
    tiny-model step on the 2-core CPU is faster without it (docs/method.md §8)."""
    from trl import SFTTrainer

    args = kwargs["args"]
    plain = (args.loss_type == "nll" and not args.label_smoothing_factor and kwargs.get("compute_loss_func") is None
             and args.device.type == "cpu")
    return (_logits_loss_class() if plain else SFTTrainer)(**kwargs)


@functools.cache
def _logits_loss_class() -> type:
    """The subclass, defined on first use (trl and torch load lazily)."""
    import torch
    from trl import SFTTrainer

    class LogitsLossSFTTrainer(SFTTrainer):
        """SFTTrainer whose training loss is the token-summed NLL of the model's own logits (divided, as trl does,
        by the batch's completion tokens), with trl's `entropy`, `mean_token_accuracy` and `num_tokens` metrics."""

        def compute_loss(self, model, inputs, return_outputs=False, num_items_in_batch=None):
            if self.aux_loss_enabled:
                return super().compute_loss(model, inputs, return_outputs, num_items_in_batch)
            mode = "train" if self.model.training else "eval"
            labels = inputs["labels"]
            outputs = model(**{k: v for k, v in inputs.items() if k != "labels"}, use_cache=False)
            logits = outputs.logits[:, :-1].float()
            target = labels[:, 1:]
            mask = target != -100
            logp = torch.log_softmax(logits, dim=-1)
            token_logp = logp.gather(-1, target.clamp(min=0).unsqueeze(-1)).squeeze(-1) * mask
            n = mask.sum() if num_items_in_batch is None else num_items_in_batch
            loss = -token_logp.sum() / torch.as_tensor(n).clamp(min=1)
            if self.args.average_tokens_across_devices and num_items_in_batch is not None:
                loss = loss * (self.accelerator.num_processes // self.get_tp_size())
            with torch.no_grad():
                lp = logp[mask]
                num_valid = self.accelerator.gather_for_metrics(mask.sum()).sum()
                entropy_sum = self.accelerator.gather_for_metrics(-(lp.exp() * lp).sum()).sum()
                correct = self.accelerator.gather_for_metrics((lp.argmax(-1) == target[mask]).sum()).sum()
            valid = num_valid.item()
            self._metrics[mode]["entropy"].append((entropy_sum / num_valid).item() if valid else 0.0)
            self._metrics[mode]["mean_token_accuracy"].append((correct / num_valid).item() if valid else 0.0)
            if mode == "train":
                seen = inputs["attention_mask"].sum() if "attention_mask" in inputs else torch.tensor(
                    inputs["position_ids"].numel(), device=inputs["position_ids"].device)  # padding-free rows
                tokens = self.accelerator.gather_for_metrics(seen).sum().item()
                self._total_train_tokens += tokens // self._tp_size
            self._metrics[mode]["num_tokens"] = [self._total_train_tokens]
            return (loss, outputs) if return_outputs else loss

    return LogitsLossSFTTrainer
