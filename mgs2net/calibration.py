"""Calibrated fix confidence: the top-1/top-2 margin → P(the top-1 tile is the right one).

The localizer's raw confidence, ``clip((s₁ − s₂) / margin_ref, 0, 1)``, is a monotone
score. The estimator reads a fix's confidence as the probability that it is a good fix
(``navfuse.estimators.base.fix_covariance_from_confidence``), so the score has to be
mapped to that probability. :class:`ConfidenceCalibration` is the map, fitted on
queries whose right tile is known (a validation split of the simulator pairs, or any
labelled flight): isotonic regression of "top-1 correct" on the margin — the
monotone, otherwise assumption-free fit (Zadrozny & Elkan 2002) — evaluated by linear
interpolation between the fitted blocks' mean margins and flat beyond them.

:func:`reliability` scores any confidence against outcomes: per-bin accuracy against
mean confidence, the expected calibration error (ECE, bin-count weighted mean of
``|accuracy − confidence|``) and the Brier score; :func:`plot_reliability` draws it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np


def raw_confidence(margin, margin_ref: float = 0.1):
    """The uncalibrated score ``clip(margin / margin_ref, 0, 1)`` of a top-1/top-2 cosine margin
    (scalar or array): monotone in the margin, *not* a probability."""
    return np.clip(np.asarray(margin, dtype=float) / margin_ref, 0.0, 1.0)


def _check(margins, correct) -> tuple[np.ndarray, np.ndarray]:
    m = np.asarray(margins, dtype=float).ravel()
    c = np.asarray(correct).ravel()
    if m.shape != c.shape:
        raise ValueError(f"{m.size} margins but {c.size} outcomes")
    if m.size == 0:
        raise ValueError("no samples")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{int(np.sum(~np.isfinite(m)))} margins are not finite")
    if not np.all(np.isin(c, (0, 1, True, False))):
        raise ValueError("outcomes must be 0/1 (top-1 wrong/right)")
    return m, c.astype(float)


@dataclass(frozen=True)
class ConfidenceCalibration:
    """Monotone map margin → P(top-1 correct): knots ``margins`` (increasing) and
    ``probabilities`` (non-decreasing, in [0, 1]), fitted on ``n_samples`` queries."""

    margins: tuple[float, ...]
    probabilities: tuple[float, ...]
    n_samples: int

    def __post_init__(self) -> None:
        m, p = np.asarray(self.margins, float), np.asarray(self.probabilities, float)
        if m.size == 0 or m.shape != p.shape:
            raise ValueError("calibration needs as many knots as probabilities (at least one)")
        if np.any(np.diff(m) <= 0) or np.any(np.diff(p) < 0) or np.any((p < 0) | (p > 1)):
            raise ValueError("calibration knots must increase and probabilities be non-decreasing in [0, 1]")

    @classmethod
    def fit(cls, margins, correct) -> "ConfidenceCalibration":
        """Isotonic regression of ``correct`` (0/1) on ``margins`` (s₁ − s₂ per query)."""
        from scipy.optimize import isotonic_regression

        m, c = _check(margins, correct)
        order = np.argsort(m, kind="stable")
        m, c = m[order], c[order]
        # ties share one value: fit on the unique margins with their counts as weights
        um, start, counts = np.unique(m, return_index=True, return_counts=True)
        mean_c = np.add.reduceat(c, start) / counts
        fit = isotonic_regression(mean_c, weights=counts.astype(float), increasing=True)
        blocks = fit.blocks
        knots, probs = [], []
        for a, b in zip(blocks[:-1], blocks[1:]):
            w = counts[a:b]
            knots.append(float(np.dot(um[a:b], w) / w.sum()))  # block's mean margin
            probs.append(float(fit.x[a]))
        return cls(tuple(knots), tuple(float(np.clip(p, 0.0, 1.0)) for p in probs), int(m.size))

    def __call__(self, margin):
        """P(top-1 correct) at ``margin`` (scalar or array)."""
        p = np.interp(np.asarray(margin, dtype=float), self.margins, self.probabilities)
        return float(p) if np.ndim(p) == 0 else p

    def to_dict(self) -> dict:
        return {"kind": "isotonic_margin_to_p_correct", "margins": list(self.margins),
                "probabilities": list(self.probabilities), "n_samples": self.n_samples}

    @classmethod
    def from_dict(cls, data: dict, source: str = "calibration") -> "ConfidenceCalibration":
        try:
            if data.get("kind") != "isotonic_margin_to_p_correct":
                raise ValueError(f"kind {data.get('kind')!r}")
            return cls(tuple(map(float, data["margins"])), tuple(map(float, data["probabilities"])), int(data["n_samples"]))
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{source}: not a navfuse confidence calibration ({err})") from err

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def load(cls, path: str | Path) -> "ConfidenceCalibration":
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"{path}: cannot read a confidence calibration ({err})") from err
        return cls.from_dict(data, str(path))


@dataclass(frozen=True)
class RegistrationAwareCalibration:
    """P(fix correct) from the descriptor margin *and* the registration: a linear score
    ``z = w·(margin, registration score, sharpness) + b`` (logistic regression, the margin's
    weight held ≥ 0 so the confidence stays monotone in the margin) mapped to a
    probability by an isotonic :class:`ConfidenceCalibration` of z. ``margin``: which
    descriptor margin it was fitted on (``"top2"``: top-1 − top-2, ``"non_neighbour"``:
    top-1 − best tile that is not a neighbour)."""

    weights: tuple[float, float, float]
    bias: float
    isotonic: ConfidenceCalibration
    margin: str = "top2"

    @staticmethod
    def features(margin, registration_score, sharpness) -> np.ndarray:
        return np.stack(np.broadcast_arrays(np.asarray(margin, float), np.asarray(registration_score, float),
                                            np.asarray(sharpness, float)), axis=-1)

    @classmethod
    def fit(cls, margin, registration_score, sharpness, correct, l2: float = 1e-3,
            margin_kind: str = "top2") -> "RegistrationAwareCalibration":
        from scipy.optimize import minimize

        X = cls.features(margin, registration_score, sharpness).reshape(-1, 3)
        y = np.asarray(correct, float).ravel()
        _check(X[:, 0], y)
        if not np.all(np.isfinite(X)):
            raise ValueError(f"{int((~np.isfinite(X)).any(axis=1).sum())} samples have non-finite features")
        mu, sd = X.mean(axis=0), X.std(axis=0) + 1e-9
        Z = (X - mu) / sd

        def loss(p):
            s = Z @ p[:3] + p[3]
            return float(np.mean(np.logaddexp(0.0, s) - y * s) + l2 * np.sum(p[:3] ** 2))

        res = minimize(loss, np.zeros(4), method="L-BFGS-B", bounds=[(0, None), (None, None), (None, None), (None, None)])
        w = res.x[:3] / sd
        b = float(res.x[3] - np.sum(res.x[:3] * mu / sd))
        z = X @ w + b
        return cls(tuple(float(v) for v in w), b, ConfidenceCalibration.fit(z, y), margin_kind)

    def score(self, margin, registration_score, sharpness):
        return self.features(margin, registration_score, sharpness) @ np.asarray(self.weights) + self.bias

    def probability(self, margin, registration_score, sharpness):
        """P(fix correct) for arrays (or scalars) of the three features."""
        return self.isotonic(self.score(margin, registration_score, sharpness))

    def __call__(self, margin, registration):
        """P(fix correct) of one fix: its margin and its :class:`~mgs2net.register.Registration`."""
        return float(self.probability(margin, registration.score, registration.sharpness))

    def to_dict(self) -> dict:
        return {"kind": "logistic_isotonic_margin_registration", "weights": list(self.weights), "bias": self.bias,
                "features": [f"margin_{self.margin}", "registration_score", "registration_sharpness"], "margin": self.margin,
                "isotonic": self.isotonic.to_dict()}

    @classmethod
    def from_dict(cls, data: dict, source: str = "calibration") -> "RegistrationAwareCalibration":
        try:
            if data.get("kind") != "logistic_isotonic_margin_registration":
                raise ValueError(f"kind {data.get('kind')!r}")
            margin = str(data.get("margin", str(data.get("features", ["margin_non_neighbour"])[0]).removeprefix("margin_")))
            if margin not in MARGIN_KINDS:
                raise ValueError(f"margin {margin!r} is not one of {MARGIN_KINDS}")
            weights = tuple(map(float, data["weights"]))
            if len(weights) != 3 or not np.all(np.isfinite(weights)) or not np.isfinite(float(data["bias"])):
                raise ValueError(f"weights {data['weights']!r} / bias {data['bias']!r}: three finite weights and a finite bias")
            return cls(weights, float(data["bias"]), ConfidenceCalibration.from_dict(data["isotonic"], source), margin)
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{source}: not a registration-aware confidence calibration ({err})") from err


MARGIN_KINDS = ("top2", "non_neighbour")
CALIBRATION_KINDS = ("margin_only", "with_registration")


@dataclass(frozen=True)
class FixCalibration:
    """The CVGL fix source's confidence calibrations, fitted together on a validation
    area and saved as one JSON file: ``margin_only`` (isotonic on the descriptor margin
    ``margin``) and optionally ``with_registration``; ``default`` names the one the fix
    source uses, chosen by measurement (``benchmarks/cvgl_fixes.py``). ``model_hash``:
    the fingerprint of the model whose margins it was fitted on (another model's
    margins mean something else: refused by the fix source). ``fitted_on``: a
    description of the data, ``metrics``: what was measured when it was chosen."""

    margin_only: ConfidenceCalibration
    with_registration: RegistrationAwareCalibration | None
    default: str
    margin: str
    model_hash: str | None = None
    fitted_on: str = ""
    metrics: dict | None = None

    def __post_init__(self) -> None:
        if self.default not in CALIBRATION_KINDS:
            raise ValueError(f"default calibration {self.default!r} is not one of {CALIBRATION_KINDS}")
        if self.default == "with_registration" and self.with_registration is None:
            raise ValueError("default 'with_registration' but no registration-aware calibration is given")
        if self.margin not in MARGIN_KINDS:
            raise ValueError(f"margin {self.margin!r} is not one of {MARGIN_KINDS}")
        if self.with_registration is not None and self.with_registration.margin != self.margin:
            raise ValueError(f"the registration-aware calibration uses margin {self.with_registration.margin!r}, "
                             f"the margin-only one {self.margin!r}")

    def to_dict(self) -> dict:
        return {"kind": "cvgl_fix_confidence_calibrations", "default": self.default, "margin": self.margin,
                "model_hash": self.model_hash, "fitted_on": self.fitted_on, "metrics": self.metrics or {},
                "margin_only": self.margin_only.to_dict(),
                "with_registration": None if self.with_registration is None else self.with_registration.to_dict()}

    @classmethod
    def from_dict(cls, data: dict, source: str = "calibration") -> "FixCalibration":
        try:
            if data.get("kind") != "cvgl_fix_confidence_calibrations":
                raise ValueError(f"kind {data.get('kind')!r}")
            reg = data.get("with_registration")
            return cls(ConfidenceCalibration.from_dict(data["margin_only"], source),
                       None if reg is None else RegistrationAwareCalibration.from_dict(reg, source),
                       str(data["default"]), str(data["margin"]), data.get("model_hash"), str(data.get("fitted_on", "")),
                       data.get("metrics"))
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{source}: not a CVGL fix calibration ({err})") from err

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1))
        return path


def load_confidence_calibration(path: str | Path):
    """A saved calibration of any kind: :class:`ConfidenceCalibration` (margin-only),
    :class:`RegistrationAwareCalibration` or :class:`FixCalibration` (both, with the
    default), by the file's ``kind``; a clear error naming the file otherwise."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: cannot read a confidence calibration ({err})") from err
    kind = data.get("kind") if isinstance(data, dict) else None
    readers = {"isotonic_margin_to_p_correct": ConfidenceCalibration, "logistic_isotonic_margin_registration": RegistrationAwareCalibration,
               "cvgl_fix_confidence_calibrations": FixCalibration}
    if kind not in readers:
        raise ValueError(f"{path}: kind {kind!r} is not a confidence calibration ({', '.join(readers)})")
    return readers[kind].from_dict(data, str(path))


def reliability(confidence, correct, bins: int = 10) -> dict:
    """Calibration of ``confidence`` against 0/1 ``correct``: equal-width bins on [0, 1]
    with count, mean confidence and accuracy; ECE and Brier score."""
    p, c = _check(confidence, correct)
    if np.any((p < 0) | (p > 1)):
        raise ValueError("confidences must lie in [0, 1]")
    idx = np.minimum((p * bins).astype(int), bins - 1)
    rows, ece = [], 0.0
    for b in range(bins):
        sel = idx == b
        n = int(sel.sum())
        if n == 0:
            continue
        conf, acc = float(p[sel].mean()), float(c[sel].mean())
        ece += n / p.size * abs(acc - conf)
        rows.append({"bin": [b / bins, (b + 1) / bins], "count": n, "mean_confidence": conf, "accuracy": acc})
    return {"ece": float(ece), "brier": float(np.mean((p - c) ** 2)), "accuracy": float(c.mean()),
            "mean_confidence": float(p.mean()), "count": int(p.size), "bins": rows}


def plot_reliability(curves: dict[str, dict], path: str | Path, title: str = "") -> Path:
    """Reliability diagram: accuracy against mean confidence per bin for each named
    :func:`reliability` result (marker area ∝ count), the diagonal is perfect calibration."""
    from matplotlib.figure import Figure  # no pyplot: the caller's backend (a notebook's inline one) is left alone

    fig = Figure(figsize=(4.6, 4.4))
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1], "--", c="0.5", lw=0.8, label="perfectly calibrated")
    for name, rel in curves.items():
        x = [r["mean_confidence"] for r in rel["bins"]]
        y = [r["accuracy"] for r in rel["bins"]]
        size = [20 + 200 * r["count"] / rel["count"] for r in rel["bins"]]
        line, = ax.plot(x, y, "-", lw=1.0, label=f"{name} (ECE {rel['ece']:.3f})")
        ax.scatter(x, y, s=size, color=line.get_color(), alpha=0.7)
    ax.set_xlabel("confidence")
    ax.set_ylabel("fraction with the right top-1 tile")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
