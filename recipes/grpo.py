"""GRPO of the action agent with the docs/method.md §4 reward table.

    accelerate launch recipes/grpo.py --config recipes/tiny-cpu/grpo.yaml
    accelerate launch --config_file recipes/accelerate/zero2.yaml recipes/grpo.py \
        --config recipes/qwen2.5-1.5b/grpo.yaml
"""

from trl import ModelConfig

from rulealign.cli import setup_logging
from rulealign.commands import make_parser
from rulealign.grpo import RuleGRPOConfig
from rulealign.stages.grpo import GRPOScriptArguments, run_grpo


def main() -> None:
    setup_logging()
    parser = make_parser((GRPOScriptArguments, RuleGRPOConfig, ModelConfig))
    script_args, training_args, model_args = parser.parse_args_and_config()
    run_grpo(script_args, training_args, model_args)


if __name__ == "__main__":
    main()
