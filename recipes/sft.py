"""SFT warm-up of the action agent (docs/method.md §6.3).

    accelerate launch recipes/sft.py --config recipes/tiny-cpu/sft.yaml
    python recipes/sft.py --config recipes/qwen2.5-1.5b/sft.yaml --use_peft true
"""

from trl import ModelConfig, SFTConfig

from rulealign.cli import setup_logging
from rulealign.commands import make_parser
from rulealign.stages.sft import ActionScriptArguments, run_sft


def main() -> None:
    setup_logging()
    parser = make_parser((ActionScriptArguments, SFTConfig, ModelConfig))
    script_args, training_args, model_args = parser.parse_args_and_config()
    run_sft(script_args, training_args, model_args)


if __name__ == "__main__":
    main()
