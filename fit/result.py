"""What a fit returns: estimates, uncertainty, goodness of fit, history; JSON save and reload."""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib

FORMAT = "stance_jax.fit/1"


class NotConvergedError(RuntimeError):
    """Raised by :meth:`FitResult.check` for a fit that did not converge."""


@dataclasses.dataclass
class FitResult:
    """The result of one fit (scikit-learn style: the estimates travel with their uncertainty).

    ``estimates`` and ``std_errors`` are ``{group: value}`` (scales dimensionless, parameters
    and nuisances in SI); ``correlation`` is ordered as ``free``; ``identifiability`` lists the
    eigen-directions of the Fisher information (log units), least determined first;
    ``goodness`` holds RMSE and R^2 (trajectory) or the spectrum misfit (stochastic) and
    ``curves`` the measured and model trace or spectrum; ``options["model"]`` says which model
    produced the estimates and why (``docs/fitting.md``).  ``converged`` is False, and
    ``message`` says why, whenever the optimiser did not reach a stationary point.
    """

    objective: str
    source: str
    free: list
    estimates: dict
    std_errors: dict
    correlation: list
    covariance_log: list
    identifiability: list
    converged: bool
    message: str
    iterations: int
    objective_value: float
    restart_values: list
    best_restart: int
    history: list
    goodness: dict
    curves: dict
    seed: int
    restarts: int
    start: dict
    options: dict
    groups: list
    newton_decrement: float

    def check(self) -> FitResult:
        """Return ``self`` if converged, else raise :class:`NotConvergedError` with the reason."""
        if not self.converged:
            raise NotConvergedError(f"fit of {self.source} did not converge: {self.message}")
        return self

    def interval(self, name: str, z: float = 2.0) -> tuple[float, float]:
        """``estimate -/+ z`` standard errors, computed in the fitted (log) scale for positive groups."""
        value, se = self.estimates[name], self.std_errors[name]
        group = next((g for g in self.groups if g["name"] == name), None)
        if group is not None and group["transform"] == "log" and value > 0:
            s = se / value
            return value * math.exp(-z * s), value * math.exp(z * s)
        return value - z * se, value + z * se

    def to_dict(self) -> dict:
        out = {"format": FORMAT, **dataclasses.asdict(self)}
        if self.objective == "trajectory":
            out["rmse_rad"] = self.goodness["rmse_rad"]
        return out

    def to_json(self) -> str:
        return json.dumps(_finite(self.to_dict()))

    def save(self, path, *, overwrite: bool = False) -> None:
        """Write the JSON report (atomically; refuses to replace a file unless ``overwrite``)."""
        path = pathlib.Path(path)
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
        tmp = path.with_name(path.name + ".partial")
        tmp.write_text(json.dumps(_finite(self.to_dict()), indent=1) + "\n")
        tmp.replace(path)

    @classmethod
    def load(cls, path) -> FitResult:
        """Read a report written by :meth:`save`."""
        path = pathlib.Path(path)
        try:
            document = json.loads(path.read_text())
        except FileNotFoundError:
            raise ValueError(f"{path}: no such fit report") from None
        except json.JSONDecodeError as error:
            raise ValueError(f"{path}: not valid JSON ({error})") from None
        if not isinstance(document, dict) or document.get("format") != FORMAT:
            raise ValueError(f"{path}: not a fit report (expected format {FORMAT!r})")
        fields = {f.name for f in dataclasses.fields(cls)}
        missing = sorted(fields - set(document))
        if missing:
            raise ValueError(f"{path}: fit report lacks {missing}")
        return cls(**{k: _restore(document[k]) for k in fields})

    def summary(self) -> str:
        """A short human summary: one line per group, then the goodness of fit."""
        lines = [f"{self.objective} fit of {self.source}: "
                 + (("converged" if self.message == "converged" else self.message) if self.converged
                    else f"NOT CONVERGED ({self.message})")
                 + f" after {self.iterations} iterations"]
        for name in self.free:
            lo, hi = self.interval(name)
            lines.append(f"  {name:>22s} = {self.estimates[name]:.6g} +/- {self.std_errors[name]:.2g}"
                         f"  (2-sigma {lo:.4g} .. {hi:.4g})")
        if self.objective == "trajectory":
            lines.append(f"  RMSE {self.goodness['rmse_rad']:.3g} rad, R^2 {self.goodness['r2']:.6f}")
        else:
            lines.append(f"  spectrum misfit (rms log10 ratio) {self.goodness['spectrum_log10_rms_ratio']:.2f}; "
                         f"upright {'stable' if self.goodness['upright_stable'] else 'UNSTABLE'}")
        model = self.options.get("model")
        if isinstance(model, dict):
            lines.append(f"  model: {model['used']} ({model['reason']})")
        weak = [d for d in self.identifiability if not d["determined"] or (d["sd_log_units"] or 0) > 1]
        if weak:
            top = max(weak[0]["direction"].items(), key=lambda kv: abs(kv[1]))[0]
            lines.append(f"  poorly determined direction (mostly {top}): "
                         f"sd {weak[0]['sd_log_units'] or float('inf'):.3g} in log units")
        return "\n".join(lines)


def _finite(x):
    """JSON has no inf/nan: encode them as strings."""
    if isinstance(x, float) and not math.isfinite(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def _restore(x):
    if x in ("nan", "inf", "-inf"):
        return float(x)
    if isinstance(x, dict):
        return {k: _restore(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_restore(v) for v in x]
    return x
