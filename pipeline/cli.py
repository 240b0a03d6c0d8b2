"""`rulealign <command> [--config file.yaml] [--field value ...]`: every stage from one entry point.

Each command parses its dataclass config(s) with trl.TrlParser, so YAML configs and command-line
overrides work the same way as in the recipes.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from typing import Any


def _states() -> tuple[tuple[type, ...], Callable[..., Any]]:
    from .stages.states import StatesConfig, build_states

    return (StatesConfig,), build_states


def _simulate():
    from .simulate import SimulateConfig, run_simulate

    return (SimulateConfig,), run_simulate


COMMANDS: dict[str, tuple[str, Callable[[], tuple[tuple[type, ...], Callable[..., Any]]]]] = {
    "states": ("rule-labelled state datasets (stage 1)", _states),
    "simulate": ("closed-loop HRBC runs, one JSON record per step", _simulate),
}


def register(name: str, help_text: str, loader: Callable[[], tuple[tuple[type, ...], Callable[..., Any]]]) -> None:
    COMMANDS[name] = (help_text, loader)


def _usage() -> str:
    lines = ["usage: rulealign <command> [--config FILE] [--field VALUE ...]", "", "commands:"]
    lines += [f"  {name:<12} {help_text}" for name, (help_text, _) in COMMANDS.items()]
    lines += [f"  {'run':<12} every stage of a recipe folder in order: rulealign run recipes/tiny-cpu"]
    lines += ["", "`rulealign <command> --help` lists a command's fields."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> Any:
    from . import extra_commands  # noqa: F401  (registers the commands of later stages)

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

    types, fn = COMMANDS[name][1]()
    parser = TrlParser(types, prog=f"rulealign {name}")
    try:
        configs = parser.parse_args_and_config(args=rest)
    except ValueError as e:  # a field with a bad value: say which, and stop
        print(f"rulealign {name}: {e}", file=sys.stderr)
        return 2
    fn(*configs)
    return 0


if __name__ == "__main__":  # `python -m pipeline.cli`: use the imported module, where commands register
    from pipeline.cli import main as _main

    sys.exit(_main())
