"""Models: loading real ones (AutoModelForCausalLM / AutoTokenizer, optional LoRA) and building tiny ones.

The tiny model is a `Qwen2ForCausalLM` from a `Qwen2Config` (random init) with a byte-level BPE
tokenizer trained here on the task's own text (prompts, reasoning, hints). Digits are always single
tokens, so every number is a sequence of aligned digit tokens; `<think>`/`<answer>` tags are ordinary
added tokens (trl decodes with skip_special_tokens=True, which would drop special ones).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

CHAT_TEMPLATE = (
    "{% for message in messages %}"
    "{{ '<|im_start|>' + message['role'] + '\n' + message['content'] + '<|im_end|>' + '\n' }}"
    "{% endfor %}"
    "{% if add_generation_prompt %}{{ '<|im_start|>assistant\n' }}{% endif %}"
)
SPECIAL_TOKENS = ["<|endoftext|>", "<|im_start|>", "<|im_end|>"]
MIN_VOCAB = 384
TAG_TOKENS = ["<think>", "</think>", "<answer>", "</answer>"]
UNIT_LETTER_RE = r"(?<=[=+\-0-9])[A-Za-z]|(?<=[=+\-0-9][A-Za-z])[A-Za-z]|(?<=[=+\-0-9][A-Za-z]{2})[A-Za-z]"


@dataclass
class TinyModelConfig:
    out: str = field(default="runs/tiny-model", metadata={"help": "Folder for the model + tokenizer."})
    rules: str = field(default="thermal", metadata={"help": "The rule table whose text trains the tokenizer."})
    hidden_size: int = field(default=128, metadata={"help": "Model width."})
    num_hidden_layers: int = field(default=4, metadata={"help": "Transformer blocks."})
    num_attention_heads: int = field(default=4, metadata={"help": "Attention heads."})
    num_key_value_heads: int = field(default=4, metadata={"help": "KV heads (GQA when < heads)."})
    intermediate_size: int = field(default=512, metadata={"help": "MLP width."})
    max_position_embeddings: int = field(default=512, metadata={"help": "Longest sequence."})
    vocab_size: int = field(default=1024, metadata={"help": "BPE vocabulary size (upper bound)."})
    corpus_states: int = field(default=4000, metadata={"help": "States whose text trains the tokenizer."})
    seed: int = field(default=0, metadata={"help": "Init and corpus seed."})
    tokenizer: str = field(default="task", metadata={
        "help": "'task': a small BPE trained on the task's text (vocab_size); 'qwen2.5': the real Qwen2.5 tokenizer "
                "(rulealign.qwen_tokenizer, 151,936 embedding rows as Qwen2.5-1.5B: its code path with tiny weights)."})
    overwrite: bool = field(default=False, metadata={"help": "Rebuild even if the folder exists."})

    def __post_init__(self) -> None:
        if self.tokenizer not in ("task", "qwen2.5"):
            raise ValueError(f"tokenizer={self.tokenizer!r}; allowed: ['task', 'qwen2.5']")
        for name in ("hidden_size", "num_hidden_layers", "num_attention_heads", "num_key_value_heads",
                     "intermediate_size", "max_position_embeddings", "corpus_states"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)}; allowed: an integer >= 1")
        if self.vocab_size < MIN_VOCAB:
            raise ValueError(f"vocab_size={self.vocab_size}; allowed: >= {MIN_VOCAB} (the 256 byte tokens, the chat "
                             "specials and the task's merges)")
        if self.hidden_size % self.num_attention_heads or self.num_attention_heads % self.num_key_value_heads:
            raise ValueError(f"hidden_size={self.hidden_size}, num_attention_heads={self.num_attention_heads}, "
                             f"num_key_value_heads={self.num_key_value_heads}; allowed: heads divide hidden_size "
                             "and KV heads divide heads")


def task_corpus(n_states: int = 4000, seed: int = 0, rules: str = "thermal") -> list[str]:
    """Text the pipeline writes: prompts in both styles and units, digit and word reasoning, hints."""
    from .ruletable import default_table, table_named

    if table_named(rules) is not default_table():
        return table_corpus(table_named(rules), n_states, seed)
    from .api_teacher import AUDITOR_SYSTEM
    from .ruletable import text as _t
    from .ruletable.text import full_system
    from .states import sample_states, states_to_columns
    from .teachers import _HINT_TEMPLATES, TABLE, RuleTeacher
    from .text import action_texts

    arr = sample_states(n_states, seed, "train")
    out: list[str] = []
    for style, teacher_style in (("compact", "digits"), ("full", "words")):
        cols = states_to_columns(arr, ["Q"], style, seed)  # no other unit: F must stay unseen
        rows = [{k: cols[k][i] for k in ("T", "T_low", "T_high", "T_safe_low", "T_safe_high", "a_prev", "unit")}
                for i in range(n_states)]
        out += ["\n".join(m["content"] for m in p) for p in cols["prompt"]]
        out += RuleTeacher(teacher_style).traces(rows, seed)
    for templates in _HINT_TEMPLATES.values():
        out += list(templates)
    # the full-style system prompt as one template for every unit: its unit and its answer list as placeholders
    template = full_system(TABLE, "{u}").replace(", ".join(_t.action_texts(TABLE, "{u}")) + ".", "{choices}.")
    out += [template, AUDITOR_SYSTEM, " ".join(action_texts("Q")), "user assistant system"]
    return out


def table_corpus(table: Any, n_states: int, seed: int) -> list[str]:
    """The text a rule table's pipeline writes: compact and full prompts, digits and words traces, its hints, the
    full-style system prompt and the answers."""
    from .ruletable import text as _t
    from .table_states import columns, split_states
    from .teachers import RuleTeacher

    s = split_states(table, n_states, seed, "train")
    out: list[str] = []
    for style, teacher_style in (("compact", "digits"), ("full", "words")):
        cols = columns(table, s, None, style)
        keys = [k for k in cols if k not in ("prompt", "source", "on_threshold")]
        rows = [{k: cols[k][i] for k in keys} for i in range(n_states)]
        out += ["\n".join(m["content"] for m in p) for p in cols["prompt"]]
        out += RuleTeacher(teacher_style, table=table).traces(rows, seed)
    for r in table.rules:
        out += [_t.rule_hint(table, r.name, None, v) for v in range(max(1, len(r.hints)))]
    out += [_t.full_system(table), " ".join(_t.action_texts(table)), "user assistant system"]
    return out


def build_tokenizer(corpus: list[str], vocab_size: int = 512) -> Any:
    from tokenizers import Regex, Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.Sequence(
        [
            pre_tokenizers.Split(Regex(r"</?(think|answer)>"), behavior="isolated"),
            # a unit symbol (letters right after '=', a sign or a digit) is spelled one letter per token
            pre_tokenizers.Split(Regex(UNIT_LETTER_RE), behavior="isolated"),
            pre_tokenizers.Digits(individual_digits=True),
            pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=True),
        ]
    )
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        special_tokens=SPECIAL_TOKENS,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(corpus, trainer)
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok,
        bos_token=None,
        eos_token="<|im_end|>",
        pad_token="<|endoftext|>",
        unk_token=None,
        padding_side="left",
        chat_template=CHAT_TEMPLATE,
    )
    fast.add_tokens(TAG_TOKENS)  # ordinary added tokens: they survive skip_special_tokens decoding
    return fast


def build_tiny_model(cfg: TinyModelConfig) -> Path:
    """Make and save a tiny Qwen2 model + tokenizer; reloadable with the Auto* classes."""
    import torch
    from transformers import AutoModelForCausalLM, GenerationConfig, Qwen2Config

    from .artifacts import atomic_dir, check_replaceable, is_fresh, write_manifest

    out = Path(cfg.out)
    check_replaceable(out, "tiny-model")
    if not cfg.overwrite and is_fresh(out, cfg):
        logger.info("tiny-model: %s is up to date, skipping", out)
        return out
    torch.manual_seed(cfg.seed)
    if cfg.tokenizer == "qwen2.5":
        from .qwen_tokenizer import VOCAB_ROWS, build_qwen25_tokenizer

        tok, rows = build_qwen25_tokenizer(), VOCAB_ROWS
    else:
        tok = build_tokenizer(task_corpus(cfg.corpus_states, cfg.seed, cfg.rules), cfg.vocab_size)
        rows = len(tok)
    mcfg = Qwen2Config(
        vocab_size=rows,
        hidden_size=cfg.hidden_size,
        intermediate_size=cfg.intermediate_size,
        num_hidden_layers=cfg.num_hidden_layers,
        num_attention_heads=cfg.num_attention_heads,
        num_key_value_heads=cfg.num_key_value_heads,
        max_position_embeddings=cfg.max_position_embeddings,
        tie_word_embeddings=True,
        pad_token_id=tok.pad_token_id,
        eos_token_id=tok.eos_token_id,
        bos_token_id=None,
    )
    model = AutoModelForCausalLM.from_config(mcfg)
    model.generation_config = GenerationConfig(eos_token_id=tok.eos_token_id, pad_token_id=tok.pad_token_id,
                                               do_sample=False, max_new_tokens=128)
    with atomic_dir(out, "tiny-model") as tmp:
        model.save_pretrained(tmp)
        tok.save_pretrained(tmp)
        n_params = sum(p.numel() for p in model.parameters())
        write_manifest(tmp, cfg, "tiny-model", {"parameters": n_params, "vocab": len(tok)})
    logger.info("tiny-model: %d parameters, vocab %d -> %s", n_params, len(tok), out)
    return out


GENERIC_TOKENIZER_CLASSES = ("TokenizersBackend", "PreTrainedTokenizerFast")


def load_tokenizer(name_or_path: str, revision: str | None = None, trust_remote_code: bool = False) -> Any:
    """AutoTokenizer, except for a folder whose tokenizer is a generic `tokenizer.json` (the tiny model's): that one
    is loaded as saved. AutoTokenizer would pick the model type's class (Qwen2Tokenizer for a Qwen2 config), which
    rebuilds the pre-tokenizer from Qwen's pattern and so drops the tiny tokenizer's own rules (one token per
    unit-symbol letter): `le` in `+2le` became one learned token instead of two opaque letters."""
    import json

    from transformers import AutoTokenizer, PreTrainedTokenizerFast

    cfg = Path(name_or_path) / "tokenizer_config.json"
    generic = False
    if cfg.is_file() and (Path(name_or_path) / "tokenizer.json").is_file():
        try:
            generic = json.loads(cfg.read_text()).get("tokenizer_class") in GENERIC_TOKENIZER_CLASSES
        except ValueError:
            generic = False
    if generic:
        tok = PreTrainedTokenizerFast.from_pretrained(name_or_path, padding_side="left")
    else:
        tok = AutoTokenizer.from_pretrained(name_or_path, revision=revision, trust_remote_code=trust_remote_code,
                                            padding_side="left")
    if tok.pad_token is None:
        tok.pad_token = tok.eos_token
    return tok


def model_init_kwargs(model_args: Any, device_map: Any = None) -> dict[str, Any]:
    """kwargs for from_pretrained from trl's ModelConfig (dtype, attention implementation, remote code)."""
    import torch

    dtype = getattr(model_args, "dtype", None) or getattr(model_args, "torch_dtype", None) or "auto"
    if dtype not in ("auto", None):
        dtype = getattr(torch, dtype) if isinstance(dtype, str) else dtype
    kw: dict[str, Any] = {
        "revision": getattr(model_args, "model_revision", None),
        "trust_remote_code": bool(getattr(model_args, "trust_remote_code", False)),
        "dtype": dtype,
    }
    if getattr(model_args, "attn_implementation", None):
        kw["attn_implementation"] = model_args.attn_implementation
    if device_map is not None:
        kw["device_map"] = device_map
    return kw


def load_model(model_args: Any, device_map: Any = None) -> tuple[Any, Any]:
    """(model, tokenizer) from trl's ModelConfig; LoRA (peft) when model_args.use_peft."""
    from transformers import AutoModelForCausalLM

    path = model_args.model_name_or_path
    tok = load_tokenizer(path, getattr(model_args, "model_revision", None),
                         bool(getattr(model_args, "trust_remote_code", False)))
    model = AutoModelForCausalLM.from_pretrained(path, **model_init_kwargs(model_args, device_map))
    if getattr(model_args, "use_peft", False):
        from peft import get_peft_model
        from trl import get_peft_config

        model = get_peft_model(model, get_peft_config(model_args))
    return model, tok


DEVICE_RE = r"^(cpu|cuda(:\d+)?|mps|xpu(:\d+)?)$"


def check_device(device: str | None) -> str | None:
    """None (cuda when available, else cpu) or a torch device name."""
    import re

    if device is not None and not re.match(DEVICE_RE, device):
        raise ValueError(f"device={device!r}; allowed: cpu, cuda, cuda:N, mps, xpu (or leave it unset)")
    return device


def looks_local(name: str) -> bool:
    """A path rather than a hub id (hub ids are exactly 'org/name')."""
    return name.startswith((".", "/", "~", "runs/")) or name.count("/") != 1 or Path(name).exists()


def load_for_inference(path: str, device: str | None = None, dtype: str = "auto") -> tuple[Any, Any]:
    """A trained checkpoint (full model or LoRA adapter folder) ready for generation."""
    import torch
    from transformers import AutoModelForCausalLM

    check_device(device)
    if looks_local(str(path)) and not Path(path).is_dir():
        raise FileNotFoundError(f"model={str(path)!r}: no such checkpoint folder (a hub model is named 'org/name')")
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    p = Path(path)
    if (p / "adapter_config.json").is_file():
        from peft import AutoPeftModelForCausalLM

        model = AutoPeftModelForCausalLM.from_pretrained(path, dtype=dtype).merge_and_unload()
    else:
        model = AutoModelForCausalLM.from_pretrained(path, dtype=dtype)
    model.to(device).eval()
    tok = load_tokenizer(path)
    return model, tok


# --------------------------------------------------------------------------------------------
# Unit symbols as opaque symbols (docs/method.md §8): the letter tokens keep random embeddings
# --------------------------------------------------------------------------------------------
SYMBOL_FILE = "symbol_embeddings.json"


def symbol_token_ids(tok: Any) -> list[int]:
    """Ids of the single-letter tokens (A-Z, a-z) a unit symbol is spelled with."""
    from .states import LETTERS

    vocab = tok.get_vocab()
    return sorted(vocab[c] for c in LETTERS if c in vocab)


def symbol_vectors(n: int, dim: int, std: float, seed: int) -> Any:
    """The fixed set of letter embeddings: n seeded N(0, std^2) vectors (nearly orthogonal in `dim`)."""
    import torch

    g = torch.Generator(device="cpu").manual_seed(seed)
    return torch.randn(n, dim, generator=g) * std


def assign_symbol_rows(model: Any, ids: list[int], vectors: Any, perm: Any = None) -> None:
    """Letter i's row (input embedding; the tied output head shares it) := vectors[perm[i]] (perm None: i)."""
    import torch

    w = model.get_input_embeddings().weight
    v = vectors if perm is None else vectors[perm]
    with torch.no_grad():
        w[ids] = v.to(w.device, w.dtype)


def freeze_symbol_rows(model: Any, ids: list[int]) -> Any:
    """Zero the gradient of the letter rows, so no training step moves them (returns the hook handle)."""
    import torch

    w = model.get_input_embeddings().weight
    mask = torch.ones(w.shape[0], 1, dtype=w.dtype, device=w.device)
    mask[ids] = 0
    return w.register_hook(lambda grad: grad * mask.to(grad.device, grad.dtype))


def symbol_embedding_callback(tok: Any, std: float = 0.1, seed: int = 0) -> Any:
    """SFT callback for `symbol_embeddings: shuffled`. The 52 letter tokens share one fixed set of 52 random
    vectors (no gradient); every step the vectors are dealt to the letters in a fresh random order, so no letter
    keeps an embedding of its own and the model must copy the unit symbol it is shown, whatever its letters. The
    saved model deals vector i to letter i: F (never in any training row) has a vector of exactly the same kind,
    used by other letters during training, as every letter the pool holds."""
    import torch
    from transformers import TrainerCallback

    ids = symbol_token_ids(tok)

    class SymbolEmbeddings(TrainerCallback):
        def __init__(self) -> None:
            self.hook = None
            self.vectors = None
            self.rng = torch.Generator(device="cpu").manual_seed(seed + 1)

        def on_train_begin(self, args, state, control, model=None, **kw):
            if self.hook is None:
                self.hook = freeze_symbol_rows(model, ids)
            self.vectors = symbol_vectors(len(ids), model.get_input_embeddings().weight.shape[1], std, seed)

        def on_step_begin(self, args, state, control, model=None, **kw):
            assign_symbol_rows(model, ids, self.vectors, torch.randperm(len(ids), generator=self.rng))

        def on_train_end(self, args, state, control, model=None, **kw):
            assign_symbol_rows(model, ids, self.vectors)

        def on_save(self, args, state, control, model=None, **kw):
            pass  # a checkpoint holds the step's deal; resuming re-deals from on_step_begin

    return SymbolEmbeddings()


def write_symbol_marker(folder: str | Path, tok: Any, std: float, seed: int) -> None:
    import json

    Path(folder).mkdir(parents=True, exist_ok=True)
    (Path(folder) / SYMBOL_FILE).write_text(json.dumps({"mode": "shuffled", "std": std, "seed": seed,
                                                        "token_ids": symbol_token_ids(tok)}) + "\n")


def read_symbol_marker(folder: str | Path) -> dict[str, Any] | None:
    import json

    p = Path(folder) / SYMBOL_FILE
    return json.loads(p.read_text()) if p.is_file() else None
