"""Rule tables: a controller's readings, spec, thresholds, ordered rules, actions and reward cases as data
(a YAML file; the README's "Rule tables" section is the format). schema.py reads and checks a table, engine.py
labels states, sample.py draws states over the declared ranges, text.py writes prompts, traces and hints and
parses answers, rewards.py classifies answers, check.py is `rulealign rules check`."""

from .schema import RuleTable, RuleTableError, load_table, resolve_table_path

__all__ = ["RuleTable", "RuleTableError", "load_table", "resolve_table_path"]
