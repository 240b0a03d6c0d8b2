"""The report (Markdown + self-contained HTML with PNG plots) from saved evaluation records.

    python eval/report.py --eval_dir runs/tiny-cpu/eval --out runs/tiny-cpu/report
"""

import logging

from pipeline.commands import make_parser
from pipeline.report import ReportConfig, build_report


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    (cfg,) = make_parser((ReportConfig,)).parse_args_and_config()
    build_report(cfg)


if __name__ == "__main__":
    main()
