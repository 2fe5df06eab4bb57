"""`python -m artic_est.cli`: the `artic-est` command."""

import sys

from . import main

sys.exit(main())
