"""`rulealign <command> [--config file.yaml] [--field value ...]`: every stage from one entry point.

Each command parses its dataclass config(s) with trl.TrlParser, so YAML configs and command-line
overrides work the same way as in the recipes. The commands are `rulealign.commands.COMMANDS`.
"""

from __future__ import annotations

import logging
import sys
from typing import Any

from .commands import COMMANDS, make_parser


def _usage() -> str:
    lines = ["usage: rulealign <command> [--config FILE] [--field VALUE ...]", "", "commands:"]
    lines += [f"  {name:<12} {c.help}" for name, c in COMMANDS.items()]
    lines += [f"  {'run':<12} every stage of a recipe folder in order: rulealign run recipes/tiny-cpu"]
    lines += [f"  {'rules':<12} check a rule table and show its prompts and traces: rulealign rules check FILE"]
    lines += ["", "`rulealign <command> --help` lists a command's fields."]
    return "\n".join(lines)


def expected_errors() -> tuple[type[BaseException], ...]:
    """Errors of input and environment (a bad field, a missing file, a refused endpoint): one line, exit 2.
    Anything else is a bug and keeps its traceback."""
    import yaml

    from .agents import ControllerError
    from .api_teacher import TeacherError
    from .artifacts import ArtifactPathError
    from .control import ControlStopped

    return (ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError, yaml.YAMLError,
            UnicodeDecodeError, ArtifactPathError, TeacherError, ControlStopped, ControllerError)


def _one_line(e: BaseException) -> str:
    import yaml

    if isinstance(e, yaml.YAMLError):  # yaml's own message spans lines with a context excerpt
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        return f"invalid YAML{where}: {getattr(e, 'problem', None) or e}"
    if isinstance(e, UnicodeDecodeError):
        return f"not a UTF-8 text file (byte {e.start}: {e.reason}); give a JSON/YAML text file"
    return " ".join(str(e).split()) or type(e).__name__


class _DropMessage(logging.Filter):
    def __init__(self, text: str) -> None:
        super().__init__()
        self.text = text

    def filter(self, record: logging.LogRecord) -> bool:
        return self.text not in record.getMessage()


# INFO lines a library repeats every step: accelerate's gather_for_metrics says this for each micro-batch of a
# length-less sampler (transformers' batch_rebalance), four lines a step in the demo's SFT
_REPEATED = {"accelerate.accelerator": "The used dataset had no length"}


def setup_logging() -> None:
    """INFO logging for the stages (`rulealign`, the recipes' scripts), without library INFO lines repeated every
    training step (they drowned the stages' own progress lines)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    for name, text in _REPEATED.items():
        log = logging.getLogger(name)
        if not any(isinstance(f, _DropMessage) and f.text == text for f in log.filters):
            log.addFilter(_DropMessage(text))


def main(argv: list[str] | None = None) -> Any:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name == "rules":
        from .ruletable.check import main as rules_main

        return rules_main(rest)
    if name != "run" and name not in COMMANDS:
        print(f"rulealign: unknown command {name!r}; allowed: {sorted(COMMANDS)}\n\n{_usage()}", file=sys.stderr)
        return 2
    setup_logging()
    try:
        if name == "run":
            from .runner import main as run_main

            return run_main(rest)
        types, fn = COMMANDS[name].load()
        configs = make_parser(types, prog=f"rulealign {name}").parse_args_and_config(args=rest)
        fn(*configs)
        return 0
    except expected_errors() as e:
        if debug:
            raise
        print(f"rulealign {name}: {_one_line(e)} (--debug shows the traceback)", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
