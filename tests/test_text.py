import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rulealign.text import (
    action_text,
    fmt_signed,
    parse_action,
    parse_completion,
    render_prompt,
    render_prompts,
    unit_of_prompt,
)


@pytest.mark.parametrize("a, q, f", [(-2, "-2Q", "-2F"), (-1, "-Q", "-F"), (0, "0", "0"), (1, "+Q", "+F"),
                                     (2, "+2Q", "+2F")])
def test_action_text_round_trip(a, q, f):
    assert action_text(a) == q and action_text(a, "F") == f
    assert parse_action(f"<think>x</think><answer>{q}</answer>") == a
    assert parse_action(f"<think>x</think>\n<answer>{f}</answer>", "F") == a


def test_action_text_rejects_bad_action():
    with pytest.raises(ValueError, match="allowed"):
        action_text(3)


@pytest.mark.parametrize(
    "text",
    [
        "<answer>+Q</answer> trailing",
        "<think>a</think><answer>+Q</answer><answer>+Q</answer>",
        "<think>a<answer>+Q</answer>",
        "<think>a</think><think>b</think><answer>+Q</answer>",
        "<answer>+3Q</answer>",
        "<answer>++Q</answer>",
        "<answer>Q</answer>",
        "<answer>+q</answer>",
        "<answer>+F</answer>",  # other unit than the prompt's
        "<answer>+ Q</answer>",
        "+Q",
        "",
        "<think></think>",
        "<answer>-0</answer>",
    ],
)
def test_strict_parser_rejects(text):
    assert parse_action(text, "Q") is None


def test_parser_accepts_messages_and_whitespace():
    msg = [{"role": "assistant", "content": "  <think> T>=shi </think>\n<answer> -2Q </answer>\n"}]
    p = parse_completion(msg)
    assert p.action == -2 and p.has_think and p.reasoning.strip() == "T>=shi"
    assert parse_action("<answer>0</answer>") == 0  # reasoning is optional for the action, not for format


@settings(max_examples=2000, deadline=None)
@given(st.one_of(st.text(), st.binary(), st.integers(), st.none(), st.lists(st.dictionaries(st.text(), st.text())),
                 st.text(alphabet="<>/answerthink+-2QF0 \n", max_size=60)))
def test_parser_is_total(x):
    p = parse_completion(x, "Q")
    assert p.action in (None, -2, -1, 0, 1, 2)


@given(st.integers(-2, 2), st.sampled_from(["Q", "F", "kW"]), st.text(alphabet="abc <>=+-.0123\n", max_size=40))
def test_any_reasoning_keeps_answer(a, unit, reasoning):
    reasoning = reasoning.replace("<", "").replace(">", "")
    assert parse_action(f"<think>{reasoning}</think><answer>{action_text(a, unit)}</answer>", unit) == a


def test_fixed_width_numbers():
    assert fmt_signed(74) == "+007.4" and fmt_signed(-53) == "-005.3" and fmt_signed(0) == "+000.0"
    assert fmt_signed(1234) == "+123.4" and fmt_signed(-1000) == "-100.0" and fmt_signed(2500) == "+250.0"
    assert fmt_signed(74, width=2) == "+07.4"


@pytest.mark.parametrize("style", ["compact", "full"])
@pytest.mark.parametrize("unit", ["Q", "F"])
def test_prompts_carry_unit(style, unit):
    m = render_prompt(252, 230, 270, 200, 300, 1, unit, style)
    assert unit_of_prompt(m) == unit
    text = "\n".join(x["content"] for x in m)
    assert f"+{unit}" in text
    if style == "full":
        assert m[0]["role"] == "system" and "safety_high" in text and "latch_heat" in text
        assert "25.2" in text
    else:
        assert "T=+025.2" in text and "shi=+030.0" in text
        assert "T=+125.2" in "\n".join(x["content"] for x in render_prompt(1252, 0, 0, 0, 0, 0, unit, style))
        assert "T=-005.3" in "\n".join(x["content"] for x in render_prompt(-53, 0, 0, 0, 0, 0, unit, style))
    hinted = render_prompt(252, 230, 270, 200, 300, 1, unit, style, hint="Wait... check hi")
    assert hinted[-1]["content"].endswith("Hint: Wait... check hi")


def test_render_prompts_batch_and_bad_style():
    out = render_prompts([252, 100], [230, 80], [270, 120], [200, 50], [300, 150], [0, -1], ["Q", "F"])
    assert len(out) == 2 and "prev=-F" in out[1][0]["content"]
    with pytest.raises(ValueError, match="allowed"):
        render_prompts([1], [1], [1], [1], [1], [0], style="verbose")
