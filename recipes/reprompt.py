"""Distillation of the Reprompt Agent (docs/method.md §6.7): SFT on (state, wrong completion) -> Wait... hint.

    accelerate launch recipes/reprompt.py --config recipes/tiny-cpu/reprompt.yaml
"""

from trl import ModelConfig, SFTConfig

from rulealign.cli import setup_logging
from rulealign.commands import make_parser
from rulealign.stages.reprompt import RepromptScriptArguments, run_reprompt


def main() -> None:
    setup_logging()
    parser = make_parser((RepromptScriptArguments, SFTConfig, ModelConfig))
    script_args, training_args, model_args = parser.parse_args_and_config()
    run_reprompt(script_args, training_args, model_args)


if __name__ == "__main__":
    main()
