"""``python -m pyidapbc.report RESULTS_DIR``."""

import sys

from . import main

sys.exit(main())
