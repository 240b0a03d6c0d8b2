"""The profile stage: failures of the action agent, near-threshold blocks drawn until enough are found."""

import collections

import pytest
from datasets import load_from_disk

import rulealign.stages.profile as profile
from rulealign.agents import Generation
from rulealign.stages.profile import ProfileConfig, run_profile

HOLD = "<think>\nx\n</think>\n<answer>0Q</answer>"  # a parsable answer: right only where the rules hold


class HoldBackend:
    """Answers `0Q` to every prompt: wrong on every state whose expert action is not 0."""

    path = None

    def __init__(self):
        self.calls = collections.Counter()

    def generate(self, prompts, do_sample=None, seed=None):
        self.calls["sampled" if do_sample else "greedy"] += len(prompts)
        return [Generation(HOLD, 5, 0.0) for _ in prompts]


def profile_with(tmp_path, monkeypatch, name, **kw):
    import rulealign.agents as agents

    backend = HoldBackend()
    monkeypatch.setattr(agents.TransformersBackend, "from_path", classmethod(lambda cls, *a, **k: backend))
    blocks = []
    real = profile._threshold_rows

    def spy(n, seed, stream):
        rows = real(n, seed, stream)
        blocks.append((stream, seed, rows))
        return rows

    monkeypatch.setattr(profile, "_threshold_rows", spy)
    cfg = ProfileConfig(model=str(tmp_path / "model"), out=str(tmp_path / name), episodes=1, steps=10,
                        threshold_states=50, heldout_states=20, sample_passes=1, **kw)
    run_profile(cfg)
    drawn = [b for b in blocks if b[0] != "heldout_failures"]
    return load_from_disk(cfg.out)["train"], drawn, backend


def test_profile_draws_further_blocks_until_it_has_its_target_failures(tmp_path, monkeypatch):
    one, drawn1, _ = profile_with(tmp_path, monkeypatch, "one", target_failures=10_000)
    more, drawn3, backend = profile_with(tmp_path, monkeypatch, "more", target_failures=10_000,
                                         max_threshold_states=150)
    assert len(drawn1) == 1 and len(drawn3) == 3
    # the first block is the one-block profile's; the others are new states from their own stream
    assert drawn3[0][2] == drawn1[0][2]
    assert [b[0] for b in drawn3] == ["profile", "profile_more", "profile_more"]
    assert drawn3[1][2] != drawn3[2][2] and drawn3[1][2] != drawn3[0][2]
    assert backend.calls["greedy"] >= 150 and len(more) > len(one)
    # a target met in the first block draws no more
    few, drawn_few, _ = profile_with(tmp_path, monkeypatch, "few", target_failures=5, max_threshold_states=150)
    assert len(drawn_few) == 1 and len(few) == 5


def test_profile_refuses_a_cap_below_one_block(tmp_path):
    with pytest.raises(ValueError, match="max_threshold_states=10 is below threshold_states=50; allowed: 0"):
        ProfileConfig(out=str(tmp_path), threshold_states=50, max_threshold_states=10)
