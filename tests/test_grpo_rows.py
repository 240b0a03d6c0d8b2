"""The verified SFT term of GRPO (verified_bonus): where a completion leaves the rules' own trace."""

import pytest
import torch

from rulealign.grpo.rows import fit_advantages, rule_divergence, token_at, verified_advantages
from rulealign.states import draw_units, mixed_states, states_to_columns
from rulealign.teachers import RuleTeacher


@pytest.fixture(scope="module")
def tok():
    from rulealign.models import build_tokenizer, task_corpus

    return build_tokenizer(task_corpus(300, 0), 1024)


def rows(n=40, seed=3):
    arr = mixed_states(n, seed, "train", 0.75, threshold_fraction=0.9)  # negatives and 3-digit numbers too
    cols = states_to_columns(arr, ["Q"], "compact", seed, draw_units(n, seed, ["Q"], 0.5))
    return [dict(zip(cols, v)) for v in zip(*cols.values())]


def test_rule_divergence_finds_the_first_wrong_character_and_ignores_surrounding_whitespace():
    e = "<think>\nshi ++ 66 24 < no\n</think>\n<answer>+Q</answer>"
    assert rule_divergence(e, e) is None
    assert rule_divergence("\n " + e + "\n", e) is None
    wrong = e.replace("66 24", "66 25")
    assert rule_divergence(wrong, e) == e.index("66 24") + 4
    assert rule_divergence("  " + wrong, e) == e.index("66 24") + 4 + 2  # an index into the completion as given
    assert rule_divergence(e[:20], e) == 20  # stopped early: the first missing character
    assert rule_divergence(e + " extra", e) == len(e)


def test_token_at_names_the_token_that_holds_the_character(tok):
    for r in rows():
        text = RuleTeacher("digits").trace(r)
        ids = tok(text, add_special_tokens=False)["input_ids"]
        assert tok.decode(ids, skip_special_tokens=True) == text
        for char in range(0, len(text), 7):
            j = token_at(tok, ids, char)
            assert len(tok.decode(ids[:j], skip_special_tokens=True)) <= char
            assert len(tok.decode(ids[:j + 1], skip_special_tokens=True)) > char
        assert token_at(tok, ids, len(text) + 5) == len(ids) - 1  # past the end: the last token


def test_a_miscopied_digit_is_located_at_its_own_token(tok):
    teacher = RuleTeacher("digits")
    for r in rows():
        want = teacher.trace(r)
        i = next(k for k, c in enumerate(want) if c.isdigit())
        got = want[:i] + str((int(want[i]) + 1) % 10) + want[i + 1:]
        ids = tok(got, add_special_tokens=False)["input_ids"]
        j = token_at(tok, ids, rule_divergence(got, want))
        before = tok.decode(ids[:j], skip_special_tokens=True)
        assert want.startswith(before) and not want.startswith(tok.decode(ids[:j + 1], skip_special_tokens=True))


def test_verified_bonus_adds_the_sft_term_on_the_rules_own_traces_only():
    adv = torch.tensor([0.0, 0.0, 0.6, -0.6, -0.4])  # an all-alike group (advantage 0) and a mixed one
    out = verified_advantages(adv, 3, [None, 1, None, 0, 2], bonus=0.5)
    assert out.shape == (5, 3)
    assert torch.equal(out[0], torch.full((3,), 0.5))  # verified in a group with no GRPO signal: the SFT term alone
    assert torch.equal(out[1], torch.zeros(3))  # off the trace: GRPO's own advantage (0), no bonus
    assert torch.allclose(out[2], torch.full((3,), 1.1)) and torch.equal(out[3], torch.full((3,), -0.6))
    assert torch.equal(out[4], torch.full((3,), -0.4))  # one advantage on every token, as trl's
    assert torch.equal(adv, torch.tensor([0.0, 0.0, 0.6, -0.6, -0.4]))  # its input is not changed


def test_verified_bonus_must_be_a_nonnegative_number():
    from rulealign.grpo import RuleGRPOConfig

    with pytest.raises(ValueError, match=r"verified_bonus=-1.0; allowed: a number >= 0"):
        RuleGRPOConfig(output_dir="x", use_cpu=True, bf16=False, verified_bonus=-1.0)


def test_per_token_advantages_are_cut_to_the_batch_trl_trimmed():
    adv = torch.arange(10.0).reshape(2, 5)
    ids = torch.zeros(2, 3, dtype=torch.long)  # trl dropped the batch's last two all-padding columns
    out = fit_advantages({"advantages": adv, "completion_ids": ids})
    assert torch.equal(out["advantages"], torch.tensor([[0.0, 1.0, 2.0], [5.0, 6.0, 7.0]]))
    one = {"advantages": torch.tensor([0.5, -0.5]), "completion_ids": ids}
    assert fit_advantages(one) is one  # one advantage per completion: trl's own shape, untouched
    same = {"advantages": adv, "completion_ids": torch.zeros(2, 5, dtype=torch.long)}
    assert fit_advantages(same) is same
