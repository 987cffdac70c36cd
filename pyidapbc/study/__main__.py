"""``python -m pyidapbc.study STUDY.toml``."""

import sys

from . import main

sys.exit(main())
