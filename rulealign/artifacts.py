"""Artifacts on disk: atomic writes, manifests that record the config that made them, dataset cards.

A stage writes into `<out>.tmp-<pid>` and renames it to `<out>` when done, so a crash never leaves
a half-written artifact under the final name; `is_fresh(out, config)` tells a rerun to skip it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import platform
import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)
MANIFEST = "manifest.json"
# Config fields that do not change what an artifact contains: never part of its hash.
NON_SEMANTIC = ("push_to_hub", "overwrite", "report_to", "logging_steps", "disable_tqdm")


def jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if hasattr(obj, "to_dict") and callable(obj.to_dict) and not isinstance(obj, dict):
        try:
            return jsonable(obj.to_dict())
        except TypeError:
            pass
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    if hasattr(obj, "item"):
        return obj.item()
    return str(obj)


def config_hash(config: Any, ignore: tuple[str, ...] = ()) -> str:
    """A config's key. A `rules` field (a rule table's name or path) counts by the table file's content, so editing
    the table makes what was made from it stale."""
    d = jsonable(config)
    if isinstance(d, dict):
        d = {k: v for k, v in d.items() if k not in ignore and k not in NON_SEMANTIC}
        if isinstance(d.get("rules"), str):
            from .ruletable import resolve_table_path

            d["rules"] = {"table": d["rules"], "digest": file_digest(resolve_table_path(d["rules"]))}
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("rulealign", "torch", "transformers", "trl", "peft", "datasets", "accelerate", "numpy"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return out


def read_manifest(out: str | Path) -> dict[str, Any] | None:
    p = Path(out) / MANIFEST
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError:
        return None


def _is_checkpoint(folder: Path) -> bool:
    return (folder / "trainer_state.json").is_file()


def _datasets_state(path: Path) -> bytes | None:
    """A `datasets` split's state.json without its `_fingerprint` (a hash of the code that made the data, not of
    the data: editing a stage's map function would change it for the same rows); None if it is not one."""
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(d, dict) or "_fingerprint" not in d or "_data_files" not in d:
        return None
    d.pop("_fingerprint")
    return json.dumps(d, sort_keys=True).encode()


def _is_datasets_cache(name: str) -> bool:
    """`datasets` writes `cache-<fingerprint>.arrow` beside a split that a reader maps or filters: derived data, not
    the artifact's (reading an artifact must not make it stale)."""
    return name.startswith("cache-") and name.endswith(".arrow")


def content_digest(folder: str | Path) -> str:
    """SHA-256 of what an artifact holds: every file's path and bytes, except the manifests (they carry a finish
    time), the cards (README.md: descriptions, not data), trainer checkpoints (folders holding
    trainer_state.json: resumption points that no later stage reads) and the caches `datasets` writes for its
    readers, and without a `datasets` split's fingerprint (a hash of the code that made it). Two makings of the
    same data (a redrawn states set, retraced traces) give the same digest."""
    root = Path(folder)
    h = hashlib.sha256()
    for dirpath, dirnames, filenames in os.walk(root):
        d = Path(dirpath)
        dirnames[:] = sorted(n for n in dirnames if not n.startswith(".") and not _is_checkpoint(d / n))
        for name in sorted(filenames):
            if name in (MANIFEST, "README.md") or name.startswith(".") or _is_datasets_cache(name):
                continue
            rel = (d / name).relative_to(root).as_posix()
            state = _datasets_state(d / name) if name == "state.json" else None
            f = hashlib.sha256(state) if state is not None else _file_sha256(d / name)
            h.update(rel.encode() + b"\0" + f.digest())
    return h.hexdigest()[:16]


def input_identity(*paths: Any) -> list[dict[str, Any] | None]:
    """What an output was made from, by content: each input's digest (an artifact folder: `content_digest`, also of
    a folder that is not one of ours, such as a user's model; a file: its bytes; a hub name or a word such as 'rule':
    itself; None for none). Part of a stage's freshness key, so an input rebuilt or edited with other content makes
    its outputs stale, and one rebuilt with the same content (a forced or flip-flopped upstream stage that made the
    same data) does not."""
    out: list[dict[str, Any] | None] = []
    for p in paths:
        if not p:
            out.append(None)
            continue
        path = Path(str(p))
        if path.is_dir():
            out.append({"content": _cached_digest(path)})
        elif path.is_file():
            out.append({"file": file_digest(path)})
        else:
            out.append({"name": str(p)})
    return out


_DIGESTS: dict[tuple, str] = {}


def _cached_digest(folder: Path) -> str:
    """`content_digest`, computed once per process for a folder whose files (names, sizes, times) are unchanged. A
    folder written to in the last seconds is digested anew: a file rewritten within one timestamp tick with the
    same size would show the same signature."""
    stats = [(str(f), f.stat()) for f in folder.rglob("*") if f.is_file()]
    if not stats or time.time() - max(st.st_mtime for _, st in stats) < 2.0:
        return content_digest(folder)
    key = (str(folder.resolve()), hash(tuple(sorted((n, st.st_size, st.st_mtime_ns) for n, st in stats))))
    if key not in _DIGESTS:
        _DIGESTS[key] = content_digest(folder)
    return _DIGESTS[key]


def is_fresh(out: str | Path, config: Any, ignore: tuple[str, ...] = ()) -> bool:
    """True when `out` holds a finished artifact made by the same config and still holds what its manifest says it
    holds (a file edited, replaced or deleted by hand since makes it stale)."""
    m = read_manifest(out)
    if m is None or m.get("config_hash") != config_hash(config, ignore) or not m.get("complete", False):
        return False
    if m.get("content_digest") and content_digest(out) != m["content_digest"]:
        logger.warning("%s: its files are not those its manifest recorded (changed by hand?): made again", out)
        return False
    return True


def _file_sha256(path: str | Path) -> Any:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h


def file_digest(path: str | Path) -> str:
    """SHA-256 of one file's bytes (a data file a stage reads that is not an artifact of its own)."""
    return _file_sha256(path).hexdigest()[:16]


def write_text_atomic(path: str | Path, text: str) -> None:
    """`text` to a temporary file beside `path`, renamed over it when complete (a crash leaves the old file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_json_atomic(path: str | Path, obj: Any) -> None:
    write_text_atomic(path, json.dumps(jsonable(obj), indent=2, sort_keys=True))


def write_jsonl_atomic(path: str | Path, records: Any) -> int:
    """One JSON object per line, written to a temporary file beside `path` and renamed when complete."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.is_dir():
        raise ArtifactPathError(f"output path {str(path)!r} is a folder; give a file name (e.g. {path / 'out.jsonl'})")
    remove_stale_temporaries(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    n = 0
    with open(tmp, "w") as f:
        for rec in records:
            f.write(json.dumps(jsonable(rec)) + "\n")
            n += 1
    os.replace(tmp, path)
    return n


class ArtifactPathError(ValueError):
    """An output path holds something that is not a previous artifact of the same stage."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(out: Path) -> list[Path]:
    """Remove what a killed run left beside `out` (`NAME.tmp-PID`, `.NAME.tmp-PID`, `NAME.old-PID` of dead PIDs)."""
    removed = []
    if not out.parent.is_dir():
        return removed
    for p in out.parent.iterdir():
        for prefix in (f"{out.name}.tmp-", f".{out.name}.tmp-", f"{out.name}.old-"):
            tail = p.name[len(prefix):] if p.name.startswith(prefix) else ""
            if tail.isdigit() and not _pid_alive(int(tail)):
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
                removed.append(p)
    if removed:
        logger.info("removed %d leftover(s) of an interrupted run beside %s", len(removed), out)
    return removed


def check_replaceable(out: str | Path, stage: str | None) -> None:
    """Raise unless `out` is absent, an empty folder, or a previous artifact of `stage` (its manifest says so). A
    stage's --overwrite reruns it over its own artifact; nothing replaces what is not one (a user's files, another
    stage's artifact)."""
    out = Path(os.path.abspath(out))
    if not out.exists() and not out.is_symlink():
        return
    if not out.is_dir():
        raise ArtifactPathError(f"output path {str(out)!r} is an existing file, not a {stage or 'artifact'} folder; "
                                "choose another path or remove it")
    if not any(out.iterdir()):
        return
    m = read_manifest(out)
    if stage is None or (m is not None and m.get("stage") == stage):
        return
    what = f"a {m.get('stage')!r} artifact" if m else "files that are not a rulealign artifact"
    raise ArtifactPathError(f"output path {str(out)!r} holds {what}; a {stage!r} stage replaces only its own "
                            "previous output (also with --overwrite). Choose another path, or remove it yourself")


@contextmanager
def atomic_dir(out: str | Path, stage: str | None = None) -> Iterator[Path]:
    """Yield a temporary folder beside `out`; on success it replaces `out`, on error (the swap's included) it is
    removed. `out` may only hold a previous artifact of the same `stage` (see check_replaceable); the check runs
    before any work and again before the swap."""
    out = Path(os.path.abspath(out))  # `..` or `.` name a real folder (and its parent), not an empty name
    check_replaceable(out, stage)
    out.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out)
    tmp = out.with_name(f"{out.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = out.with_name(f"{out.name}.old-{os.getpid()}")
    try:
        check_replaceable(out, stage)
        if out.exists():
            os.replace(out, old)
        try:
            os.replace(tmp, out)
        except BaseException:
            if old.exists() and not out.exists():
                os.replace(old, out)  # the previous artifact stays where it was
            raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(old, ignore_errors=True)


def write_manifest(folder: str | Path, config: Any, stage: str, extra: dict | None = None,
                   ignore: tuple[str, ...] = ()) -> dict[str, Any]:
    m = {
        "stage": stage,
        "config": jsonable(config),
        "config_hash": config_hash(config, ignore),
        "versions": versions(),
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "content_digest": content_digest(folder),
        "complete": True,
        **(extra or {}),
    }
    write_json_atomic(Path(folder) / MANIFEST, m)
    return m


def dataset_card(title: str, description: str, config: Any, stats: dict[str, Any] | None = None,
                 tags: tuple[str, ...] = ("rulealign", "control", "thermal")) -> str:
    cfg = json.dumps(jsonable(config), indent=2, sort_keys=True)
    lines = ["---", "tags:"] + [f"- {t}" for t in tags] + ["---", "", f"# {title}", "", description, ""]
    if stats:
        lines += ["## Statistics", "", "| quantity | value |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in stats.items()] + [""]
    lines += ["## Config that made it", "", "```json", cfg, "```", "",
              f"Made with rulealign; versions: `{json.dumps(versions())}`.", ""]
    return "\n".join(lines)


def save_dataset_dir(
    dataset: Any, out: str | Path, config: Any, stage: str, card: str, extra: dict | None = None,
    also: Any = None,
) -> Path:
    """Save a Dataset/DatasetDict atomically with README.md (card) and manifest.json beside it; `also(folder)` writes
    the artifact's other files first (the manifest's digest covers everything it holds)."""
    out = Path(out)
    # datasets writes no shard for an empty split, and `load_from_disk` then fails with an IndexError: give every
    # empty split one (empty) shard, so that e.g. a hints stage whose STaR filter kept nothing stays loadable and the
    # next stage can say why it cannot go on
    if hasattr(dataset, "keys"):  # a DatasetDict
        empty = [k for k in dataset.keys() if len(dataset[k]) == 0]
        kwargs = {"num_shards": {k: 1 if k in empty else None for k in dataset.keys()}} if empty else {}
    else:
        kwargs = {"num_shards": 1} if len(dataset) == 0 else {}
    with atomic_dir(out, stage) as tmp:
        dataset.save_to_disk(str(tmp), **kwargs)
        (tmp / "README.md").write_text(card)
        if also is not None:
            also(tmp)
        write_manifest(tmp, config, stage, extra)
    logger.info("wrote %s", out)
    return out


def push_dataset(dataset: Any, repo_id: str, card_path: str | Path | None = None, private: bool = False) -> None:
    """Push a dataset and its card to the Hub (needs network and a token)."""
    dataset.push_to_hub(repo_id, private=private)
    if card_path is not None and Path(card_path).is_file():
        from huggingface_hub import HfApi

        HfApi().upload_file(path_or_fileobj=str(card_path), path_in_repo="README.md", repo_id=repo_id,
                            repo_type="dataset")
