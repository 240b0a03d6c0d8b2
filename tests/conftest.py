import os
import sys
from pathlib import Path

import pytest

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
if os.environ.get("PYTEST_XDIST_WORKER"):  # `make test` runs two workers on a 2-core machine: one thread each
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture
def board():
    """A fake TCLab board on a pseudo-terminal (its firmware's protocol, TCLabModel physics), 50x real time."""
    from rulealign.plants.fake_tclab import FakeBoard

    fb = FakeBoard(speedup=50.0)
    yield fb
    fb.close()
