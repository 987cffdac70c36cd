"""``python -m pyidapbc.config``: print the key reference of study files."""

import sys

from .doc import reference

sys.stdout.write(reference())
