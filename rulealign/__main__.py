"""`python -m rulealign <command> ...` is `rulealign <command> ...`."""

import sys

from rulealign.cli import main

sys.exit(main())
