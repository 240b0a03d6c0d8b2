"""The three evaluation protocols (docs/method.md §7) for any set of controllers.

    python eval/run.py --config recipes/tiny-cpu/eval.yaml
    python eval/run.py --controllers hrbc runs/tiny-cpu/grpo openai:gpt-4o --api_base_url https://api.openai.com/v1
"""

from rulealign.cli import setup_logging
from rulealign.commands import make_parser
from rulealign.stages.evaluate import EvalConfig, run_evaluate


def main() -> None:
    setup_logging()
    (cfg,) = make_parser((EvalConfig,)).parse_args_and_config()
    run_evaluate(cfg)


if __name__ == "__main__":
    main()
