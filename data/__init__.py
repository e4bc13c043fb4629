"""Data files made by this project: the thesis parameter set and synthetic traces.

Installed as the package ``stance_jax.data`` so the code finds them with ``importlib.resources``.
"""
