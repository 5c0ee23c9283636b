"""`python -m experiments.report`: see :mod:`experiments.report._runner`."""

import sys

from ._runner import main

sys.exit(main())
