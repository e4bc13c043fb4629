"""``python -m stance_jax`` runs the ``stance`` command."""

import sys

from .cli import console

sys.exit(console())
