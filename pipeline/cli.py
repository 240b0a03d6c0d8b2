"""`rulealign <command> [--config file.yaml] [--field value ...]`: every stage from one entry point.

Each command parses its dataclass config(s) with trl.TrlParser, so YAML configs and command-line
overrides work the same way as in the recipes. The commands are `pipeline.commands.COMMANDS`.
"""

from __future__ import annotations

import logging
import sys
from typing import Any

from .commands import COMMANDS


def _usage() -> str:
    lines = ["usage: rulealign <command> [--config FILE] [--field VALUE ...]", "", "commands:"]
    lines += [f"  {name:<12} {c.help}" for name, c in COMMANDS.items()]
    lines += [f"  {'run':<12} every stage of a recipe folder in order: rulealign run recipes/tiny-cpu"]
    lines += ["", "`rulealign <command> --help` lists a command's fields."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> Any:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name == "run":
        from .runner import main as run_main

        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
        return run_main(rest)
    if name not in COMMANDS:
        print(f"rulealign: unknown command {name!r}; allowed: {sorted(COMMANDS)}\n\n{_usage()}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    from trl import TrlParser

    types, fn = COMMANDS[name].load()
    parser = TrlParser(types, prog=f"rulealign {name}")
    try:
        configs = parser.parse_args_and_config(args=rest)
    except ValueError as e:  # a field with a bad value: say which, and stop
        print(f"rulealign {name}: {e}", file=sys.stderr)
        return 2
    fn(*configs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
