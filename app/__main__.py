"""``python -m embody``: the ``embody`` command."""

import sys

from .cli import entry

sys.exit(entry())
