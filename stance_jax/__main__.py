"""``python -m stance_jax`` runs the ``stance`` command."""

from .cli import console

console()
