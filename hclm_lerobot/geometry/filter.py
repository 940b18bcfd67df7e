"""Trajectory low-pass filters: zero-phase Butterworth (offline) and first-order (streaming).

Offline, :func:`lowpass_trajectory` runs a Butterworth filter forward and backward
(``scipy.signal.sosfiltfilt``): no phase lag, and the magnitude response is ``|H(f)|²`` — at
the cut-off ``|H|² = 1/2``, i.e. -6.02 dB (twice the single pass's -3.01 dB).

Online, :class:`OnlineLowPass` is the causal first-order filter
``y_k = y_{k-1} + α (x_k - y_{k-1})``, ``α = dt / (τ + dt)``, ``τ = 1 / (2π f_c)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from hclm_lerobot.errors import ConfigError, GeometryError
from hclm_lerobot.geometry.se3 import check_quat, quat_normalize, quat_sign_continuous

__all__ = ["LowPassConfig", "lowpass_trajectory", "lowpass_pose_trajectory", "OnlineLowPass"]


def _check_rate(cutoff_hz: float, sample_rate_hz: float) -> None:
    if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0.0):
        raise ConfigError(f"{sample_rate_hz=} must be finite and > 0")
    nyquist_hz = 0.5 * sample_rate_hz
    if not (math.isfinite(cutoff_hz) and 0.0 < cutoff_hz < nyquist_hz):
        raise ConfigError(f"{cutoff_hz=} must be in (0, Nyquist = sample_rate_hz / 2 = {nyquist_hz})")


@dataclass(frozen=True)
class LowPassConfig:
    """Zero-phase Butterworth low-pass: cut-off [Hz], sample rate [Hz], order (per pass)."""

    cutoff_hz: float
    sample_rate_hz: float
    order: int = 2

    def __post_init__(self) -> None:
        _check_rate(float(self.cutoff_hz), float(self.sample_rate_hz))
        if isinstance(self.order, bool) or not isinstance(self.order, int) or self.order < 1:
            raise ConfigError(f"{self.order=} must be an integer >= 1")

    @property
    def nyquist_hz(self) -> float:
        return 0.5 * self.sample_rate_hz

    @cached_property
    def sos(self) -> np.ndarray:
        """Second-order sections (n_sections, 6) of the single-pass Butterworth filter."""
        import scipy.signal  # deferred: the import costs seconds at every CLI start

        sos = scipy.signal.butter(self.order, self.cutoff_hz, btype="low", fs=self.sample_rate_hz, output="sos")
        sos.flags.writeable = False
        return sos

    @property
    def padlen(self) -> int:
        """scipy's default edge padding for ``sosfiltfilt``: ``3 (2 n_sections + 1 - n_trailing_zeros)``."""
        sos = self.sos
        ntaps = 2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
        return 3 * ntaps


def lowpass_trajectory(x, cfg: LowPassConfig) -> np.ndarray:
    """Zero-phase low-pass of a sampled trajectory along axis 0: ``y = sosfiltfilt(sos, x)``.

    x: (N, ...) finite, sampled at ``cfg.sample_rate_hz``; returns float64 of the same shape.
    Edges are padded by odd reflection with ``padlen = min(cfg.padlen, N - 1)``: scipy needs
    ``N > padlen``, so a short trajectory (N <= cfg.padlen) is padded by all it has, which
    keeps constant and linear signals exact but lets edge transients reach further in.
    A single sample (N = 1) is returned unchanged.
    """
    a = np.asarray(x, dtype=np.float64)
    if a.ndim < 1 or a.shape[0] < 1:
        raise GeometryError(f"x must have shape (N, ...) with N >= 1, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise GeometryError("x contains non-finite values (nan or inf)")
    n = a.shape[0]
    if n == 1:
        return a.copy()
    import scipy.signal

    return scipy.signal.sosfiltfilt(np.array(cfg.sos), a, axis=0, padtype="odd", padlen=min(cfg.padlen, n - 1))


def lowpass_pose_trajectory(pos, quat, cfg: LowPassConfig) -> tuple[np.ndarray, np.ndarray]:
    """Low-pass a pose trajectory: pos (N, 3) [m], unit quat (N, 4) -> same shapes.

    Positions: :func:`lowpass_trajectory`. Quaternions: made sign-continuous (first sample's
    sign kept), filtered component-wise, renormalised — a good approximation of rotation
    averaging when neighbouring samples are close (< a few tens of degrees apart).
    """
    p = np.asarray(pos, dtype=np.float64)
    q = check_quat(quat, name="quat")
    if p.ndim != 2 or p.shape[1] != 3 or q.ndim != 2 or p.shape[0] != q.shape[0]:
        raise GeometryError(f"need pos (N, 3) and quat (N, 4) with the same N, got {p.shape} and {q.shape}")
    return lowpass_trajectory(p, cfg), quat_normalize(lowpass_trajectory(quat_sign_continuous(q), cfg))


class OnlineLowPass:
    """Causal first-order low-pass for streaming signals of a fixed shape.

    ``y_k = y_{k-1} + α (x_k - y_{k-1})`` with ``α = dt / (τ + dt)``, ``τ = 1 / (2π f_c)`` [s].
    Its step response is ``1 - (1 - α)^k`` ≈ ``1 - exp(-t/τ)`` (63.2 % at ``t = τ``) for
    ``dt << τ``. Until the first :meth:`update` (or a :meth:`reset` with a value) it holds no
    state; the first sample then initialises it (``y_0 = x_0``, no start-up transient).
    """

    def __init__(self, cutoff_hz: float, dt_s: float) -> None:
        cutoff_hz = float(cutoff_hz)
        dt_s = float(dt_s)
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ConfigError(f"{dt_s=} must be finite and > 0")
        _check_rate(cutoff_hz, 1.0 / dt_s)
        self.cutoff_hz = cutoff_hz
        self.dt_s = dt_s
        self.tau_s = 1.0 / (2.0 * math.pi * cutoff_hz)
        self.alpha = dt_s / (self.tau_s + dt_s)
        self._y: np.ndarray | None = None

    @classmethod
    def from_config(cls, cfg: LowPassConfig) -> "OnlineLowPass":
        """Same cut-off and rate as ``cfg`` (its ``order`` does not apply: this filter is first order)."""
        return cls(cfg.cutoff_hz, 1.0 / cfg.sample_rate_hz)

    @property
    def value(self) -> np.ndarray | None:
        """Current output ``y_k`` (a copy), or None before the first sample."""
        return None if self._y is None else self._y.copy()

    def reset(self, x0=None) -> None:
        """Forget the state; with ``x0``, start from ``y = x0`` instead of the next sample."""
        self._y = None if x0 is None else self._check(x0, new=True)

    def update(self, x) -> np.ndarray:
        """Feed one sample ``x`` (fixed shape) and return ``y_k`` (a copy)."""
        xk = self._check(x, new=self._y is None)
        if self._y is None:
            self._y = xk.copy()
        else:
            self._y = self._y + self.alpha * (xk - self._y)
        return self._y.copy()

    def _check(self, x, new: bool) -> np.ndarray:
        a = np.array(x, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            raise GeometryError("OnlineLowPass input contains non-finite values (nan or inf)")
        if not new and a.shape != self._y.shape:
            raise GeometryError(f"OnlineLowPass input shape {a.shape} != state shape {self._y.shape}; call reset()")
        return a
