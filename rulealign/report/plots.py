"""The report's figures (matplotlib, PNG), drawn from per-step records."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..metrics import CONFUSION_COLS
from ..rules import ACTIONS
from .render import pct

OUTCOME_COLORS = {"pass": "#2ca02c", "reprompt_success": "#1f77b4", "failure": "#d62728"}


def _episode(recs: list[dict[str, Any]], ep: int) -> list[dict[str, Any]]:
    return sorted((r for r in recs if r["episode"] == ep), key=lambda r: r["step"])


def plot_trace(recs, ep: int, path: Path, title: str) -> None:
    import matplotlib.pyplot as plt

    e = _episode(recs, ep)
    t = np.array([r["step"] for r in e])
    T = np.array([r["T_exact"] for r in e])
    fig, ax = plt.subplots(figsize=(9, 3.6))
    ax.axhspan(e[0]["T_low"], e[0]["T_high"], color="#bbbbbb", alpha=0.35, label="target band")
    ax.axhline(e[0]["T_safe_low"], color="k", ls=":", lw=0.8)
    ax.axhline(e[0]["T_safe_high"], color="k", ls=":", lw=0.8, label="safety limits")
    ax.plot(t, T, color="k", lw=1.0, label="T")
    ax.plot(t, [r["T_out"] for r in e], color="#ff7f0e", lw=0.8, alpha=0.7, label="T_out")
    for o, c in OUTCOME_COLORS.items():
        m = np.array([r["outcome"] == o for r in e])
        if m.any():
            ax.scatter(t[m], T[m], s=9 if o == "pass" else 22, color=c, zorder=3, label=f"{o} ({m.sum()})")
    ax.set_xlabel("step")
    ax.set_ylabel("°C")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=3, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_vs_hrbc(agent_recs, hrbc_recs, eps: list[int], path: Path, label: str) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(eps), figsize=(4 * len(eps), 3.2), squeeze=False)
    for ax, ep in zip(axes[0], eps):
        a, h = _episode(agent_recs, ep), _episode(hrbc_recs, ep)
        ax.axhspan(a[0]["T_low"], a[0]["T_high"], color="#bbbbbb", alpha=0.35)
        ax.plot([r["T_exact"] for r in h], "r-.", lw=1.2, label="HRBC")
        ax.plot([r["T_exact"] for r in a], "k-", lw=0.9, label=label)
        ax.set_title(f"episode {ep} (T_set {a[0]['T_set']:.1f})", fontsize=9)
        ax.set_xlabel("step")
    axes[0][0].set_ylabel("°C")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_starts(recs, path: Path, title: str) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4), sharey=True)
    for ax, (name, amb) in zip(axes, (("cold start", 22.0), ("hot start", 28.0))):
        eps = sorted({r["episode"] for r in recs if abs(r["T_out"] - amb) < 1e-9})
        for ep in eps:
            e = _episode(recs, ep)
            ax.plot([r["T_exact"] for r in e], lw=0.9)
        if eps:
            e0 = _episode(recs, eps[0])
            ax.axhspan(e0[0]["T_low"], e0[0]["T_high"], color="#bbbbbb", alpha=0.35)
        ax.set_title(f"{name}: T_out = {amb:.0f} °C, T_set = 25", fontsize=9)
        ax.set_xlabel("step")
    axes[0].set_ylabel("°C")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_learning_curves(dirs: list[str], path: Path) -> list[list[str]]:
    """Held-out accuracy against training wall time (from each stage's learning_curve.jsonl)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.4))
    rows = []
    for d in dirs:
        f = Path(d) / "learning_curve.jsonl"
        if not f.is_file():
            continue
        pts = [json.loads(x) for x in f.read_text().splitlines() if x.strip()]
        ax.plot([p["train_seconds"] / 60 for p in pts], [100 * p["accuracy"] for p in pts], "o-", label=Path(d).name)
        rows += [[Path(d).name, str(p["step"]), f"{p['train_seconds']:.0f}", pct(p["accuracy"])] for p in pts]
    ax.set_xlabel("training wall time (min)")
    ax.set_ylabel("held-out greedy accuracy (%)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return rows


def plot_latency(recs, path: Path, title: str) -> None:
    import matplotlib.pyplot as plt

    lat = np.array([r["latency_s"] for r in recs]) * 1000
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.hist(lat, bins=60, color="#777777")
    for q, c in ((50, "g"), (95, "b"), (99, "r")):
        v = np.percentile(lat, q)
        ax.axvline(v, color=c, ls="--", label=f"p{q} = {v:.1f} ms")
    ax.set_xlabel("latency per step, all attempts (ms)")
    ax.set_ylabel("steps")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_confusion(summary: dict[str, Any], path: Path, title: str) -> None:
    import matplotlib.pyplot as plt

    conf = np.array(summary["confusion"])
    fig, ax = plt.subplots(figsize=(4.8, 3.8))
    ax.imshow(np.log1p(conf), cmap="Blues")
    ax.set_xticks(range(len(CONFUSION_COLS)), [str(c) if c is not None else "inv" for c in CONFUSION_COLS])
    ax.set_yticks(range(len(ACTIONS)), [str(a) for a in ACTIONS])
    ax.set_xlabel("agent (final)")
    ax.set_ylabel("expert")
    for i in range(conf.shape[0]):
        for j in range(conf.shape[1]):
            if conf[i, j]:
                ax.text(j, i, str(conf[i, j]), ha="center", va="center", fontsize=7)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)




def plot_tclab(agent_recs, hrbc_recs, eps: list[int], path: Path, label: str) -> None:
    """TCLab twin episodes: T against the band (HRBC dashed), and heater 1's power below."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(eps), figsize=(4.2 * len(eps), 4.6), squeeze=False, sharex=True,
                             gridspec_kw={"height_ratios": [2, 1]})
    for j, ep in enumerate(eps):
        a = _episode(agent_recs, ep)
        h = _episode(hrbc_recs, ep) if hrbc_recs else []
        ax, bx = axes[0][j], axes[1][j]
        ax.axhspan(a[0]["T_low"], a[0]["T_high"], color="#bbbbbb", alpha=0.35, label="band")
        if h:
            ax.plot([r["T_exact"] for r in h], "r-.", lw=1.0, label="HRBC")
        ax.plot([r["T_exact"] for r in a], "k-", lw=0.9, label=label)
        ax.set_title(f"episode {ep} (T_set {a[0]['T_set']:.1f})", fontsize=9)
        bx.step(range(len(a)), [r["actuator"] if r["actuator"] is not None else np.nan for r in a], "k-", lw=0.8,
                where="post")
        bx.set_ylim(-3, 103)
        bx.set_xlabel("step (5 s)")
    axes[0][0].set_ylabel("T1 (°C)")
    axes[1][0].set_ylabel("heater 1 (%)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
