"""Accuracy metrics of torque/speed estimates against plant truth (pure numpy, deterministic).

Contract (docs/architecture.md)::

    evaluate(truth: dict[str, ndarray], est: dict[str, ndarray]) -> dict

``truth`` has ``'t'`` (s, increasing), ``'phase'`` (0 none, 1 torque, 2 inertia; docs/conventions.md)
and signals named after docs/conventions.md (``T_c T_c1 T_c2 T_o`` and optionally ``T_L omega_t
omega_o omega_w``...). ``est`` has its own ``'t'``, the same signal names and optionally ``'valid'``.

Definitions (docs/accuracy.md):

- **Resampling**: each truth instant takes the *latest* estimate issued at or before it (zero-order
  hold, causal: a future estimate is never used). Truth instants before the first estimate, or whose
  held estimate is not valid / not finite, are *not counted*; ``valid_fraction`` reports the counted
  share of each window.
- **Scale** of a signal: peak |truth| over the whole scenario (fixed per signal, *not* per window,
  so an open clutch's near-zero torque does not blow the ratio up). ``NRMSE = RMS error / scale``.
- **Windows**: ``all``; ``shift`` = torque or inertia phase dilated by ±``margin`` (0.5 s);
  ``steady`` = phase 0 and outside ``shift``; ``torque`` = phase 1; ``inertia`` = phase 2.
- **Lag**: the delay (s, positive = estimate late) that maximises the cross-correlation of the
  mean-removed estimate and truth over the window's counted samples, searched within ±``max_lag``
  and refined to sub-sample resolution by a parabola through the peak and its neighbours; ``None``
  when the best correlation lies on the edge of the search range (no resolvable delay).
"""
from __future__ import annotations

import math
from typing import Iterable, Mapping

import numpy as np

__all__ = ["evaluate", "resample_zoh", "windows", "lag_xcorr", "WINDOWS", "DEFAULT_SIGNALS",
           "TORQUE_SIGNALS", "lag_from_curves", "window_figures", "window_summary"]

WINDOWS = ("all", "steady", "shift", "torque", "inertia")
TORQUE_SIGNALS = ("T_c", "T_c1", "T_c2", "T_o", "T_L")
DEFAULT_SIGNALS = TORQUE_SIGNALS + ("omega_t", "omega_o", "omega_w")
_EPS_SCALE = 1e-9


def resample_zoh(t_est: np.ndarray, x_est: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Causal zero-order hold of ``x_est(t_est)`` onto ``t``.

    Returns ``(x, has)``: ``x[k]`` is the latest estimate with ``t_est <= t[k]`` (NaN where none),
    ``has[k]`` tells whether one exists.
    """
    t_est = np.asarray(t_est, dtype=float)
    x_est = np.asarray(x_est)
    t = np.asarray(t, dtype=float)
    idx = np.searchsorted(t_est, t, side="right") - 1
    has = idx >= 0
    out = np.full(t.shape, np.nan, dtype=float)
    out[has] = x_est[idx[has]]
    return out, has


def windows(t: np.ndarray, phase: np.ndarray, margin: float = 0.5) -> dict[str, np.ndarray]:
    """Boolean masks of the evaluation windows over the truth time base."""
    t = np.asarray(t, dtype=float)
    phase = np.asarray(phase)
    in_shift_phase = (phase == 1) | (phase == 2)
    shift = np.zeros(t.shape, dtype=bool)
    if in_shift_phase.any():
        # dilate every shift-phase sample by ±margin: mark t within [t_s - margin, t_s + margin]
        ts = t[in_shift_phase]
        lo = np.searchsorted(ts, t - margin, side="left")
        hi = np.searchsorted(ts, t + margin, side="right")
        shift = hi > lo
    return {
        "all": np.ones(t.shape, dtype=bool),
        "steady": (phase == 0) & ~shift,
        "shift": shift,
        "torque": phase == 1,
        "inertia": phase == 2,
    }


def lag_xcorr(x_true: np.ndarray, x_est: np.ndarray, mask: np.ndarray, dt: float,
              max_lag: float = 0.2) -> float:
    """Delay of ``x_est`` behind ``x_true`` (s) by masked cross-correlation, sub-sample resolution.

    Both series are on the same uniform time base ``dt``; ``mask`` selects the truth samples that
    count (a candidate shift L pairs truth[k] with est[k+L]; the pair counts only when both ends are
    counted). NaN when the window is too short or carries no variation.
    """
    x_true = np.asarray(x_true, dtype=float)
    x_est = np.asarray(x_est, dtype=float)
    mask = np.asarray(mask, dtype=bool) & np.isfinite(x_true) & np.isfinite(x_est)
    nl = int(round(max_lag / dt)) if dt > 0 else 0
    if mask.sum() < 8 or nl < 1:
        return float("nan")
    # only the span of the window (± the search range) can pair: crop to it
    idx = np.flatnonzero(mask)
    lo, hi = max(0, idx[0] - nl), min(mask.size, idx[-1] + nl + 1)
    x_true, x_est, mask = x_true[lo:hi], x_est[lo:hi], mask[lo:hi]
    n = x_true.size
    m_t = x_true[mask].mean()
    m_e = x_est[mask].mean()
    a = np.where(mask, x_true - m_t, 0.0)
    b = np.where(mask, x_est - m_e, 0.0)
    if not (np.any(a != 0.0) and np.any(b != 0.0)):
        return float("nan")
    nl = min(nl, n - 1)
    lags = np.arange(-nl, nl + 1)
    # masked, normalised cross-correlation: for each lag L only the pairs (truth[k], est[k+L]) with
    # both ends counted enter the product and both energies; all lags at once by zero-padded FFTs
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    mf = mask.astype(float)

    rf = np.fft.rfft
    Fa, Fb, Fm = rf(a, nfft), rf(b, nfft), rf(mf, nfft)

    def corr(FU, FV):
        return np.fft.irfft(np.conj(FU) * FV, nfft)[lags % nfft]

    return lag_from_curves(corr(Fa, Fb), corr(rf(a * a, nfft), Fm), corr(Fm, rf(b * b, nfft)),
                           corr(Fm, Fm), int(mask.sum()), float(np.dot(a, a)), lags, dt)


def lag_from_curves(r: np.ndarray, ea: np.ndarray, eb: np.ndarray, npair: np.ndarray, n: int, aa: float,
                    lags: np.ndarray, dt: float) -> float:
    """The lag (s) from the masked cross-correlation's pieces at each candidate shift ``lags`` (samples):
    ``r`` = sum of the mean-removed products, ``ea``/``eb`` = the energies of both ends of the pairs,
    ``npair`` = the pairs counted, ``n`` = counted samples, ``aa`` = the truth's energy over them.
    The one formula both `lag_xcorr` (whole arrays, FFT) and the streaming evaluator (running sums,
    estimator/evaluate_stream.py) use."""
    den = np.sqrt(np.maximum(ea, 0.0) * np.maximum(eb, 0.0))
    good = (den > 1e-12 * max(aa, 1e-300)) & (npair > 0.5 * n)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(good, r / np.where(good, den, 1.0), -np.inf)
    j = int(np.argmax(c))
    if not np.isfinite(c[j]) or j == 0 or j == lags.size - 1:
        return float("nan")      # no peak inside ±max_lag: the lag is not resolvable
    frac = 0.0
    if 0 < j < lags.size - 1 and np.isfinite(c[j - 1]) and np.isfinite(c[j + 1]):
        den = c[j - 1] - 2.0 * c[j] + c[j + 1]
        if den < 0:
            frac = 0.5 * (c[j - 1] - c[j + 1]) / den
    return float((lags[j] + frac) * dt)


def window_figures(n: int, sq: float, mx: float, nw: int, scale: float) -> dict:
    """One signal's figures in one window from its sums: ``n`` counted samples of ``nw`` in the window,
    ``sq`` = sum of squared errors, ``mx`` = max |error| (``lag_s`` is added by the caller)."""
    rmse = math.sqrt(sq / n) if n else float("nan")
    mx = mx if n else float("nan")
    return {"nrmse": _none_if_nan(rmse / scale), "rmse": _none_if_nan(rmse), "max_err": _none_if_nan(mx),
            "n": n, "valid_fraction": _none_if_nan(n / nw if nw else float("nan"))}


def window_summary(nw: int, n_valid: int, dt: float) -> dict:
    """A window's size, duration (``nw`` truth samples of ``dt``) and valid share."""
    return {"n": nw, "duration_s": float(nw * dt),
            "valid_fraction": _none_if_nan(float(n_valid) / nw if nw else float("nan"))}


def _none_if_nan(x: float) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def evaluate(truth: Mapping[str, np.ndarray], est: Mapping[str, np.ndarray],
             signals: Iterable[str] | None = None, margin: float = 0.5,
             max_lag: float = 0.2, lags: bool = True) -> dict:
    """Metrics of ``est`` against ``truth`` (see module docstring). Pure.

    Returns ``{"signals": {name: {"scale": s, "windows": {win: {"nrmse", "rmse", "max_err",
    "lag_s", "n", "valid_fraction"}}}}, "windows": {win: {"n", "duration_s", "valid_fraction"}},
    "valid_fraction": float}``; NaN figures (empty window, no variation) are ``None``.
    ``lags=False`` skips the cross-correlations (all ``lag_s`` None), e.g. for a tuning objective.
    """
    if "t" not in truth or "t" not in est:
        raise ValueError("evaluate: both truth and est need a 't' array")
    t = np.asarray(truth["t"], dtype=float)
    t_est = np.asarray(est["t"], dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError("evaluate: truth 't' must be a 1-D array of at least 2 samples")
    if t_est.ndim != 1 or (t_est.size > 1 and np.any(np.diff(t_est) < 0)):
        raise ValueError("evaluate: est 't' must be 1-D and non-decreasing")
    phase = np.asarray(truth.get("phase", np.zeros_like(t)))
    if phase.shape != t.shape:
        raise ValueError("evaluate: truth 'phase' must have the shape of truth 't'")
    dt = float(np.median(np.diff(t)))
    wins = windows(t, phase, margin)

    if "valid" in est:
        v_raw, has = resample_zoh(t_est, np.asarray(est["valid"], dtype=float), t)
        valid = has & (np.nan_to_num(v_raw) > 0.5)
    else:
        _, valid = resample_zoh(t_est, np.zeros(t_est.shape), t)

    if signals is None:
        signals = [s for s in DEFAULT_SIGNALS if s in truth and s in est]
    out_sig: dict[str, dict] = {}
    for name in signals:
        if name not in truth or name not in est:
            raise ValueError(f"evaluate: signal {name!r} missing in truth or est")
        x = np.asarray(truth[name], dtype=float)
        if x.shape != t.shape:
            raise ValueError(f"evaluate: truth {name!r} must have the shape of truth 't'")
        xe_raw = np.asarray(est[name], dtype=float)
        if xe_raw.shape != t_est.shape:
            raise ValueError(f"evaluate: est {name!r} must have the shape of est 't'")
        xe, _ = resample_zoh(t_est, xe_raw, t)
        ok = valid & np.isfinite(xe) & np.isfinite(x)
        finite_truth = x[np.isfinite(x)]
        scale = float(np.max(np.abs(finite_truth))) if finite_truth.size else 0.0
        scale = max(scale, _EPS_SCALE)
        err = xe - x
        per_win = {}
        for wname, w in wins.items():
            m = w & ok
            e = err[m]
            nm = int(e.size)
            per_win[wname] = window_figures(nm, float(np.dot(e, e)), float(np.max(np.abs(e))) if nm else 0.0,
                                            int(w.sum()), scale)
            per_win[wname]["lag_s"] = _none_if_nan(lag_xcorr(x, np.where(ok, xe, np.nan), m, dt, max_lag)) \
                if lags else None
        out_sig[name] = {"scale": scale, "windows": per_win}

    out_win = {wname: window_summary(int(w.sum()), int((w & valid).sum()), dt) for wname, w in wins.items()}
    return {"signals": out_sig, "windows": out_win,
            "valid_fraction": float(valid.mean()), "dt": dt, "margin_s": margin}
