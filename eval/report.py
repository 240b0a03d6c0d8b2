"""The report (Markdown + self-contained HTML with PNG plots) from saved evaluation records.

    python eval/report.py --eval_dir runs/tiny-cpu/eval --out runs/tiny-cpu/report
"""

from rulealign.cli import setup_logging
from rulealign.commands import make_parser
from rulealign.report import ReportConfig, build_report


def main() -> None:
    setup_logging()
    (cfg,) = make_parser((ReportConfig,)).parse_args_and_config()
    build_report(cfg)


if __name__ == "__main__":
    main()
