"""Rule tables: a controller's readings, spec, thresholds, ordered rules, actions and reward cases as data
(a YAML file; the README's "Rule tables" section is the format). schema.py reads and checks a table, engine.py
labels states, sample.py draws states over the declared ranges, text.py writes prompts, traces and hints and
parses answers, rewards.py classifies answers, check.py is `rulealign rules check`."""

from functools import lru_cache

from .schema import RuleTable, RuleTableError, load_table, resolve_table_path

DEFAULT_TABLE = "thermal"  # the paper's controller: what a stage uses when its recipe names no table


@lru_cache(maxsize=16)
def table_named(name: str = DEFAULT_TABLE) -> RuleTable:
    """A rule table by shipped name or path, read once per process."""
    return load_table(name)


def default_table() -> RuleTable:
    return table_named(DEFAULT_TABLE)


TABLE_FILE = "rule_table.yaml"  # the table an artifact was made with, beside it


def copy_table(folder, rules: str) -> None:
    """Put the rule table an artifact was made with beside it (what its labels mean travels with the data)."""
    import shutil
    from pathlib import Path

    Path(folder).mkdir(parents=True, exist_ok=True)
    shutil.copyfile(resolve_table_path(rules), Path(folder) / TABLE_FILE)


__all__ = ["DEFAULT_TABLE", "TABLE_FILE", "RuleTable", "RuleTableError", "copy_table", "default_table", "load_table",
           "resolve_table_path", "table_named"]
