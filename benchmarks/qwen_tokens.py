"""Prompt and completion tokens per decision under the real Qwen2.5 tokenizer (offline, rulealign.qwen_tokenizer).

The Qwen recipe's prompts (`full`: the system turn with the rules in words, the user turn with the state, the
chat template around them) and the rule teacher's traces in each reasoning style (`brief`, the Qwen recipe's;
`words`; `digits`, the tiny recipe's), on states drawn like the recipes' (the paper grid and the supported spec
range, unit Q and pool symbols), with and without a `Wait...` hint.

    python -m benchmarks.qwen_tokens [--n 2000]
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    from rulealign.qwen_tokenizer import build_qwen25_tokenizer
    from rulealign.states import STATE_KEYS, draw_units, mixed_states, rows_from_columns, states_to_columns
    from rulealign.teachers import RuleTeacher
    from rulealign.text import render_prompt

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=2000)
    args = ap.parse_args()
    tok = build_qwen25_tokenizer()
    arr = mixed_states(args.n, 7, "train", 0.6, kinds=("paper", "feasible", "hard"))
    units = draw_units(args.n, 7, ["Q"], 0.7)
    rows = rows_from_columns(states_to_columns(arr, ["Q"], "full", 7, units), STATE_KEYS)
    hint = "Wait... compare T with the upper safety limit shi again, digit by digit."

    def n_tokens(texts):
        return np.array([len(tok(t, add_special_tokens=False)["input_ids"]) for t in texts])

    def prompt_texts(style: str, with_hint: bool):
        out = []
        for r in rows:
            t = [int(round(10 * r[k])) for k in ("T", "T_low", "T_high", "T_safe_low", "T_safe_high")]
            msgs = render_prompt(*t, r["a_prev"], r["unit"], style, hint if with_hint else None)
            out.append(tok.apply_chat_template(msgs, tokenize=False, add_generation_prompt=True))
        return out

    table = [
        ("prompt, full style (chat template, system rules)", n_tokens(prompt_texts("full", False))),
        ("prompt, full style + Wait... hint", n_tokens(prompt_texts("full", True))),
        ("prompt, compact style", n_tokens(prompt_texts("compact", False))),
        ("completion, brief reasoning (Qwen recipe)", n_tokens(RuleTeacher("brief").traces(rows, 0))),
        ("completion, words reasoning", n_tokens(RuleTeacher("words").traces(rows, 0))),
        ("completion, digits reasoning (tiny recipe)", n_tokens(RuleTeacher("digits").traces(rows, 0))),
    ]
    print(f"Qwen2.5 tokenizer ({len(tok)} tokens), {args.n} states")
    print(f"{'text':<52} {'mean':>7} {'p50':>6} {'p95':>6} {'max':>6}")
    for name, x in table:
        print(f"{name:<52} {x.mean():>7.1f} {np.percentile(x, 50):>6.0f} {np.percentile(x, 95):>6.0f} {x.max():>6d}")


if __name__ == "__main__":
    main()
