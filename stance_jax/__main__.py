"""``python -m stance_jax`` runs the ``stance`` command."""

import sys

from .cli import main

sys.exit(main())
