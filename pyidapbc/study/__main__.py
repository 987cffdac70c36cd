"""``python -m pyidapbc.study STUDY.toml``."""

import gc
import sys

from . import main

code = main()
# the objects left are freed with the process: without this, the collections of the
# interpreter's shutdown took 0.6 s of a 10 s study
gc.freeze()
sys.exit(code)
