"""`python -m pipeline <command> ...` is `rulealign <command> ...`."""

import sys

from pipeline.cli import main

sys.exit(main())
