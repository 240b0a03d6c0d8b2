"""`rulealign run RECIPE_DIR`: every stage of a recipe, in order, resumable.

A recipe folder holds `pipeline.yaml` (the stage list) and one YAML per stage. A stage is skipped
at once when its stamp (the hash of its parsed YAML, its overrides and every upstream stamp) is
unchanged and its artifact is what it finished with (`artifact_state`); otherwise the stage runs
and checks its own artifact: it skips when the artifact's key (its whole config and its inputs'
content) still matches and its files are those its manifest recorded, and else rebuilds, and so
does every later stage whose inputs' content changed. Nothing finished is deleted by the runner.
A stage that was interrupted (no stamp yet) runs again and resumes from what it left (trainers
from their last checkpoint, API teachers from their request cache).
"""

from __future__ import annotations

import hashlib
import json
import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

def _stage_table() -> dict[str, Any]:
    """stage kind -> (dataclass types, function), from the one command table."""
    from .commands import COMMANDS, STAGE_KINDS

    return {k: COMMANDS[k].load() for k in STAGE_KINDS}


@dataclass
class RunConfig:
    recipe: str = field(default="recipes/tiny-cpu", metadata={"help": "Recipe folder with pipeline.yaml."})
    only: list[str] | None = field(default=None, metadata={"help": "Run only these stages (names)."})
    set: list[str] | None = field(default=None, metadata={"help": "Overrides 'stage.field=value' (repeatable)."})
    seed: int = field(default=0, metadata={
        "help": "Recipe seed. 0 runs the recipe as written; N > 0 adds 1000*N to every seed field of every stage "
                "(`seed`, `*_seed`) and writes every output under `<out>-seed<N>` instead of `<out>`."})

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"run: seed={self.seed!r}; allowed: an integer >= 0")


SEED_STEP = 1000


def seed_fields(obj: Any) -> list[str]:
    """The seed fields of a stage config: `seed` and every `*_seed` holding an integer."""
    import dataclasses

    return [f.name for f in dataclasses.fields(obj)
            if (f.name == "seed" or f.name.endswith("_seed")) and type(getattr(obj, f.name)) is int]


def shift_seeds(configs: tuple[Any, ...], recipe_seed: int) -> None:
    for obj in configs:
        for name in seed_fields(obj):
            setattr(obj, name, getattr(obj, name) + SEED_STEP * recipe_seed)


def seeded_spec(recipe: Path, spec: dict[str, Any], seed: int) -> dict[str, Any]:
    """The pipeline of recipe seed N: every `<out>/` path (stage outputs and the paths in stage args) moved to
    `<out>-seed<N>/` (seed 0: the pipeline as is)."""
    if not seed:
        return dict(spec, out=str(spec.get("out", f"runs/{recipe.name}")))
    root = str(spec.get("out", f"runs/{recipe.name}")).rstrip("/")
    new_root = f"{root}-seed{seed}"

    def move(text: str) -> str:
        return text.replace(f"{root}/", f"{new_root}/")

    def moved(st: dict[str, Any]) -> dict[str, Any]:  # its output and every path among its args
        st = dict(st, output=move(str(st["output"])))
        if "args" in st:
            st["args"] = [move(a) if isinstance(a, str) else a for a in st["args"]]
        return st

    out = dict(spec, out=new_root, stages=[moved(st) for st in spec["stages"]])
    if spec.get("report"):
        out["report"] = move(str(spec["report"]))
    return out


def seeded_recipe(recipe: Path, spec: dict[str, Any], seed: int) -> tuple[dict[str, Any], Path]:
    """The pipeline with every `<out>/` path moved to `<out>-seed<N>/`, and the folder of its rewritten stage
    configs (kept beside the runs, so what ran is on disk)."""
    root = str(spec.get("out", f"runs/{recipe.name}")).rstrip("/")
    out = seeded_spec(recipe, spec, seed)
    new_root = out["out"]

    def move(text: str) -> str:
        return text.replace(f"{root}/", f"{new_root}/")

    folder = Path(new_root) / ".recipe"
    folder.mkdir(parents=True, exist_ok=True)
    for st in spec["stages"]:
        src = recipe / st["config"]
        if src.is_file():
            text = move(src.read_text())
            dst = folder / st["config"]
            if not dst.is_file() or dst.read_text() != text:
                dst.write_text(text)
    return out, folder


def _stamp(prev: str, cfg_text: str, overrides: list[str]) -> str:
    """The runner's quick check: the stage's parsed YAML (its values: comments and layout are not part of it), its
    overrides and the stamp of the stage before it."""
    import yaml

    data = yaml.safe_load(cfg_text)
    return hashlib.sha256(json.dumps([prev, data, overrides], sort_keys=True, default=str).encode()).hexdigest()[:16]


def artifact_state(output: str | Path) -> str | None:
    """What a stage's output holds now, as its manifests say and its files confirm: a hash over every manifest under
    it (a stage's own, or one per run of the eval stage), each with whether the files still match its recorded
    digest. None when the output is missing. The runner records it when a stage finishes and skips the stage only
    while it is unchanged: a stage rebuilt by hand, or a file edited or deleted, is run again."""
    from .artifacts import MANIFEST, content_digest

    out = Path(output)
    if not out.exists():
        return None
    rows = []
    for m in sorted(out.rglob(MANIFEST)):
        folder = m.parent
        parts = folder.relative_to(out).parts
        if any(part.startswith(("checkpoint-", "stale-", "incomplete-", ".")) for part in parts):
            continue
        try:
            d = json.loads(m.read_text())
        except (OSError, ValueError):
            rows.append([str(folder.relative_to(out)), "unreadable"])
            continue
        recorded = d.get("content_digest")
        rows.append([str(folder.relative_to(out)), d.get("config_hash"), d.get("complete"), recorded,
                     recorded is None or content_digest(folder) == recorded])
    return hashlib.sha256(json.dumps(rows).encode()).hexdigest()[:16]


def load_pipeline(recipe: Path) -> dict[str, Any]:
    import yaml

    p = recipe / "pipeline.yaml"
    if not p.is_file():
        raise FileNotFoundError(f"run: {p} not found; a recipe folder needs a pipeline.yaml listing its stages")
    spec = yaml.safe_load(p.read_text()) or {}
    if not isinstance(spec, dict) or not isinstance(spec.get("stages"), list) or not spec["stages"]:
        raise ValueError(f"run: {p}: needs a non-empty list `stages:` of {{name, kind, config, output}} entries")
    table = _stage_table()
    for i, st in enumerate(spec["stages"]):
        if not isinstance(st, dict):
            raise ValueError(f"run: {p}: stages[{i}] is {st!r}; allowed: a mapping with name, kind, config, output")
        for k in ("name", "kind", "config", "output"):
            if k not in st:
                raise ValueError(f"run: {p}: stages[{i}] lacks {k!r} (needs name, kind, config, output)")
        if st["kind"] not in table:
            raise ValueError(f"run: {p}: stages[{i}].kind={st['kind']!r}; allowed: {sorted(table)}")
    return spec


def run_pipeline(cfg: RunConfig) -> dict[str, Any]:
    from .commands import make_parser

    recipe = Path(cfg.recipe)
    spec = load_pipeline(recipe)
    if cfg.seed:
        spec, recipe = seeded_recipe(recipe, spec, cfg.seed)
    table = _stage_table()
    root = Path(spec.get("out", f"runs/{recipe.name}"))
    stamps_dir = root / ".stamps"
    stamps_dir.mkdir(parents=True, exist_ok=True)
    names = [st["name"] for st in spec["stages"]]
    overrides: dict[str, list[str]] = {}
    for o in cfg.set or []:
        if "." not in o or "=" not in o:
            raise ValueError(f"run: --set {o!r}; allowed form: stage.field=value")
        stage, rest = o.split(".", 1)
        k, v = rest.split("=", 1)
        if stage not in names:
            raise ValueError(f"run: --set {o!r}: no stage {stage!r} in {recipe / 'pipeline.yaml'}; allowed: {names}")
        overrides.setdefault(stage, []).extend([f"--{k}", v])
    bad = [n for n in cfg.only or [] if n not in names]
    if bad:
        raise ValueError(f"run: --only {bad[0]!r}: no such stage; allowed: {names}")
    # Parse and validate every stage's config and overrides before anything is run or removed: a typo must
    # never cost a finished artifact.
    parsed: dict[str, tuple[Any, ...]] = {}
    for st in spec["stages"]:
        if cfg.only and st["name"] not in cfg.only:
            continue
        cfg_path = recipe / st["config"]
        if not cfg_path.is_file():
            raise FileNotFoundError(f"run: stage {st['name']!r}: config {cfg_path} not found")
        types, _ = table[st["kind"]]
        args = ["--config", str(cfg_path), *st.get("args", []), *overrides.get(st["name"], [])]
        try:
            parsed[st["name"]] = tuple(make_parser(types).parse_args_and_config(args=args))
            shift_seeds(parsed[st["name"]], cfg.seed)
        except (ValueError, SystemExit) as e:
            raise ValueError(f"run: stage {st['name']!r} ({cfg_path}, overrides {overrides.get(st['name'], [])}): "
                             f"{e}") from None
    prev = ""
    ran_before = False
    t_all = time.perf_counter()
    timings: list[tuple[str, str, float]] = []
    for i, st in enumerate(spec["stages"]):
        name, kind = st["name"], st["kind"]
        cfg_path = recipe / st["config"]
        ov = list(st.get("args", [])) + overrides.get(name, []) + ([f"recipe seed {cfg.seed}"] if cfg.seed else [])
        stamp = _stamp(prev, cfg_path.read_text(), ov)
        prev = stamp
        stamp_file = stamps_dir / f"{name}.json"
        old = json.loads(stamp_file.read_text()) if stamp_file.exists() else None
        if cfg.only and name not in cfg.only:
            continue
        head = f"[{i + 1}/{len(spec['stages'])}] {name}"
        if old and old.get("stamp") == stamp and Path(st["output"]).exists():
            # an upstream stage that ran may have made other data: then the stage checks its inputs' content itself
            if not ran_before and old.get("artifact") == artifact_state(st["output"]):
                print(f"{head}: up to date, skipped", flush=True)
                timings.append((name, "skipped", 0.0))
                continue
            # the stamp matches but the artifact is not what the stage left (rebuilt or edited by hand, a file
            # deleted): the stage checks it against its own key and its files, and makes what is stale again
            logger.warning("run: %s: %s is not what this stage finished with; the stage checks it", name,
                           st["output"])
        if old and old.get("stamp") != stamp and Path(st["output"]).exists():
            # its config or something upstream changed. Nothing is removed here: the stage compares its finished
            # artifact's key (its parsed config and its inputs' content) itself, skips what is still up to date
            # and replaces the rest atomically (a trainer moves stale checkpoints aside), so a changed comment, an
            # upgrade that changes this stamp, or an upstream remade with the same data costs no finished work
            logger.info("run: %s: config or upstream changed; the stage checks %s itself", name, st["output"])
            stamp_file.unlink()
        print(f"{head}: running ({kind}, {cfg_path})", flush=True)
        t0 = time.perf_counter()
        _, fn = table[kind]
        fn(*parsed[name])
        dt = time.perf_counter() - t0
        stamp_file.write_text(json.dumps({"stamp": stamp, "seconds": round(dt, 1), "config": str(cfg_path),
                                          "overrides": ov, "artifact": artifact_state(st["output"]),
                                          "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S")}))
        timings.append((name, "ran", dt))
        ran_before = True
        print(f"{head}: done in {dt:.0f} s (total {time.perf_counter() - t_all:.0f} s)", flush=True)
    total = time.perf_counter() - t_all
    print(f"run: {recipe} finished in {total:.0f} s")
    summary = {"timings": timings, "total_seconds": total}
    report = spec.get("report")
    if report and (Path(report) / "report.json").exists():
        from .report import headline

        h = headline(report)
        if h:
            print(f"run: report {Path(report) / 'report.md'}\n"
                  f"run: protocol (i) Acc {100 * h['accuracy']:.2f} % (first attempt "
                  f"{100 * h['first_attempt_accuracy']:.2f} %), reprompts/step {h['avg_reprompts']:.3f}, "
                  f"fallback {100 * h['fallback_rate']:.2f} %, format {100 * h['format_consistency']:.2f} %, "
                  f"IRR {100 * h.get('in_range_rate', float('nan')):.1f} %")
            summary["headline"] = h
    return summary


def _merge_repeated(argv: list[str], flags: tuple[str, ...]) -> list[str]:
    """`--set a --set b` -> `--set a b` (argparse keeps only the last occurrence of a list option)."""
    out: list[str] = []
    merged: dict[str, list[str]] = {}
    i = 0
    while i < len(argv):
        if argv[i] in flags:
            vals = merged.setdefault(argv[i], [])
            i += 1
            while i < len(argv) and not argv[i].startswith("--"):
                vals.append(argv[i])
                i += 1
        else:
            out.append(argv[i])
            i += 1
    for flag, vals in merged.items():
        out += [flag, *vals]
    return out


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and not argv[0].startswith("-"):
        argv = ["--recipe", argv[0], *argv[1:]]
    argv = _merge_repeated(argv, ("--set", "--only"))
    from .commands import make_parser

    (cfg,) = make_parser((RunConfig,)).parse_args_and_config(args=argv)
    run_pipeline(cfg)
    return 0
