"""The argument types of ``stance fit``'s name options: ``--free NAME,...``, ``--start NAME=VALUE``,
``--bounds NAME=LO:HI`` and ``--prior NAME=[lognormal:]MEAN:SD``, in plain Python: parsing the
command line imports no ``fit`` module.  The names become free quantities in :mod:`._free_names`."""

import argparse
import math


def name_list(text: str) -> list[str]:
    """``NAME,NAME,...`` (``--free``)."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME[,NAME...]")
    return names


def assignment(text: str) -> tuple[str, float]:
    """``NAME=VALUE`` (``--start``)."""
    name, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        number = None
    if not sep or not name or number is None:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=VALUE, e.g. stiffness_scale=0.8")
    if not math.isfinite(number):
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected a finite VALUE, e.g. stiffness_scale=0.8"
        )
    return name.strip(), number


def bound_range(text: str) -> tuple[str, tuple[float, float]]:
    """``NAME=LO:HI`` (``--bounds``)."""
    name, sep, rng = text.partition("=")
    lo, colon, hi = rng.partition(":")
    try:
        bounds = (float(lo), float(hi))
    except ValueError:
        bounds = None
    if not sep or not colon or not name or bounds is None:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected NAME=LO:HI, e.g. measurement_noise=1e-6:1e-3"
        )
    if not all(map(math.isfinite, bounds)):
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected a finite LO and HI, e.g. measurement_noise=1e-6:1e-3"
        )
    return name.strip(), bounds


def prior_spec(text: str) -> tuple[str, tuple | None]:
    """``NAME=MEAN:SD`` (Gaussian in the value), ``NAME=lognormal:MEAN:SD`` (log-normal of that
    mean and SD of the value: Gaussian in its log, for a positive quantity) or ``NAME=none``
    (``--prior``); the prior as ``(MEAN, SD)`` or ``("lognormal", MEAN, SD)``."""
    name, sep, rest = text.partition("=")
    lognormal = rest.strip().lower().startswith("lognormal:")
    mean, colon, sd = (rest.split(":", 1)[1] if lognormal else rest).partition(":")
    try:
        prior = None if rest.strip().lower() == "none" else (float(mean), float(sd))
    except ValueError:
        prior = ()
    if not sep or not name or prior == () or (prior is not None and not colon):
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected NAME=MEAN:SD (a Gaussian prior), NAME=lognormal:MEAN:SD or "
            "NAME=none, e.g. stiffness_scale=0.12:0.06"
        )
    if prior is not None and not all(map(math.isfinite, prior)):
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected a finite MEAN and SD, e.g. stiffness_scale=0.12:0.06"
        )
    if lognormal and not prior[0] > 0:
        raise argparse.ArgumentTypeError(
            f"{text!r}: a log-normal prior needs a positive MEAN, e.g. "
            "measurement_noise=lognormal:2e-4:1e-4"
        )
    return name.strip(), ("lognormal", *prior) if lognormal else prior
