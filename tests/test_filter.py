"""Trajectory low-pass filters: zero-phase Butterworth and the streaming first-order filter."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal
from scipy.spatial.transform import Rotation

from hclm_lerobot.errors import ConfigError, GeometryError
from hclm_lerobot.geometry import (
    LowPassConfig,
    OnlineLowPass,
    lowpass_pose_trajectory,
    lowpass_trajectory,
    quat_sign_continuous,
)

FS_HZ = 100.0
FC_HZ = 5.0
CFG = LowPassConfig(cutoff_hz=FC_HZ, sample_rate_hz=FS_HZ, order=2)


def _sine_gain_phase(f_hz: float, duration_s: float = 40.0) -> tuple[float, float]:
    """Filter sin(2π f t); least-squares fit of the middle half gives (gain, phase [rad])."""
    t = np.arange(int(duration_s * FS_HZ)) / FS_HZ
    y = lowpass_trajectory(np.sin(2 * np.pi * f_hz * t), CFG)
    mid = slice(len(t) // 4, 3 * len(t) // 4)
    A = np.column_stack([np.sin(2 * np.pi * f_hz * t[mid]), np.cos(2 * np.pi * f_hz * t[mid])])
    (a, b), *_ = np.linalg.lstsq(A, y[mid], rcond=None)
    return math.hypot(a, b), math.atan2(b, a)


def test_config_validation():
    """0 < cutoff < Nyquist, positive finite rate and an integer order >= 1 are enforced."""
    for kwargs in (
        dict(cutoff_hz=50.0, sample_rate_hz=100.0),
        dict(cutoff_hz=60.0, sample_rate_hz=100.0),
        dict(cutoff_hz=0.0, sample_rate_hz=100.0),
        dict(cutoff_hz=-1.0, sample_rate_hz=100.0),
        dict(cutoff_hz=math.nan, sample_rate_hz=100.0),
        dict(cutoff_hz=1.0, sample_rate_hz=0.0),
        dict(cutoff_hz=1.0, sample_rate_hz=math.inf),
        dict(cutoff_hz=1.0, sample_rate_hz=100.0, order=0),
        dict(cutoff_hz=1.0, sample_rate_hz=100.0, order=2.0),
        dict(cutoff_hz=1.0, sample_rate_hz=100.0, order=True),
    ):
        with pytest.raises(ConfigError):
            LowPassConfig(**kwargs)
    with pytest.raises(ConfigError, match="Nyquist"):
        LowPassConfig(cutoff_hz=50.0, sample_rate_hz=100.0)


def test_zero_phase_gain_at_cutoff_is_minus_6_db():
    """Forward-backward filtering squares |H|: at the cut-off |H|² = 1/2 (-3 dB twice = -6.02 dB)."""
    _, h = scipy.signal.sosfreqz(np.array(CFG.sos), worN=[FC_HZ / 10, FC_HZ, 5 * FC_HZ], fs=FS_HZ)
    mag2 = np.abs(h) ** 2
    assert 20 * np.log10(mag2[1]) == pytest.approx(2 * 20 * np.log10(1 / np.sqrt(2)), abs=1e-6)
    gain, phase = _sine_gain_phase(FC_HZ)
    assert gain == pytest.approx(mag2[1], rel=1e-3)
    assert gain == pytest.approx(0.5, rel=1e-3)
    assert abs(phase) < 1e-3  # zero phase: no lag


def test_passband_and_stopband_sines():
    """A sine at f_c/10 passes with < 1 % error; one at 5 f_c keeps < 5 % of its amplitude."""
    t = np.arange(int(40 * FS_HZ)) / FS_HZ
    x_lo = np.sin(2 * np.pi * FC_HZ / 10 * t)
    err = np.max(np.abs(lowpass_trajectory(x_lo, CFG) - x_lo))
    assert err < 0.01
    gain_hi, _ = _sine_gain_phase(5 * FC_HZ)
    assert gain_hi < 0.05
    _, h = scipy.signal.sosfreqz(np.array(CFG.sos), worN=[5 * FC_HZ], fs=FS_HZ)
    assert gain_hi == pytest.approx(abs(h[0]) ** 2, rel=1e-2)


def test_filters_along_axis_0_for_any_trailing_shape():
    """An (N, 2, 3) trajectory is filtered column by column along time."""
    x = np.random.default_rng(0).normal(size=(300, 2, 3))
    y = lowpass_trajectory(x, CFG)
    assert y.shape == x.shape
    np.testing.assert_allclose(y[:, 1, 2], lowpass_trajectory(x[:, 1, 2], CFG), atol=1e-14)
    # smoothing: the high-frequency content (first differences) shrinks
    assert np.std(np.diff(y, axis=0)) < 0.5 * np.std(np.diff(x, axis=0))


@pytest.mark.parametrize("n", [1, 2, 3, CFG.padlen, CFG.padlen + 1])
def test_short_trajectories_fall_back_and_keep_constants(n):
    """Trajectories with N <= padlen are still filtered (padlen = N - 1); a constant stays exact."""
    x = np.full((n, 3), [1.5, -2.0, 7.0])
    y = lowpass_trajectory(x, CFG)
    assert y.shape == x.shape
    np.testing.assert_allclose(y, x, atol=1e-12)


def test_bad_trajectory_input_rejected():
    """Empty, scalar or non-finite trajectories raise GeometryError."""
    for bad in (np.zeros((0, 3)), np.float64(1.0), np.array([0.0, np.nan, 1.0])):
        with pytest.raises(GeometryError):
            lowpass_trajectory(bad, CFG)


def test_pose_trajectory_filter():
    """Noisy, sign-flipped poses: unit, sign-continuous output closer to the clean motion than the input."""
    rng = np.random.default_rng(1)
    n = 400
    t = np.arange(n) / FS_HZ
    clean_rot = Rotation.from_rotvec(np.column_stack([0.3 * np.sin(t), 0.2 * t, 0.5 * np.cos(0.5 * t)]))
    noisy_rot = Rotation.from_rotvec(rng.normal(scale=0.02, size=(n, 3))) * clean_rot
    q_in = noisy_rot.as_quat(scalar_first=True) * rng.choice([-1.0, 1.0], size=(n, 1))
    clean_pos = np.column_stack([np.sin(t), t, 0.1 * t**2])
    p_in = clean_pos + rng.normal(scale=0.01, size=(n, 3))
    p_out, q_out = lowpass_pose_trajectory(p_in, q_in, CFG)
    np.testing.assert_allclose(np.linalg.norm(q_out, axis=1), 1.0, atol=1e-12)
    assert np.all(np.sum(q_out[1:] * q_out[:-1], axis=1) >= 0.0)
    assert np.sum(q_out[0] * quat_sign_continuous(q_in)[0]) > 0.0  # first sample's sign kept
    inner = slice(20, n - 20)
    ang_in = (noisy_rot * clean_rot.inv()).magnitude()[inner]
    ang_out = (Rotation.from_quat(q_out, scalar_first=True) * clean_rot.inv()).magnitude()[inner]
    assert np.sqrt(np.mean(ang_out**2)) < 0.5 * np.sqrt(np.mean(ang_in**2))
    err_in = np.linalg.norm(p_in - clean_pos, axis=1)[inner]
    err_out = np.linalg.norm(p_out - clean_pos, axis=1)[inner]
    assert np.sqrt(np.mean(err_out**2)) < 0.5 * np.sqrt(np.mean(err_in**2))
    with pytest.raises(GeometryError):
        lowpass_pose_trajectory(p_in[:-1], q_in, CFG)
    with pytest.raises(GeometryError, match="quat_normalize"):
        lowpass_pose_trajectory(p_in, 2.0 * q_in, CFG)


def test_online_lowpass_step_reaches_63_percent_after_tau():
    """Step response of the first-order filter is 1 - e⁻¹ ≈ 63.2 % at t = τ = 1/(2π f_c)."""
    f = OnlineLowPass(cutoff_hz=1.0, dt_s=1e-3)
    assert f.tau_s == pytest.approx(1 / (2 * np.pi))
    assert f.alpha == pytest.approx(1e-3 / (f.tau_s + 1e-3))
    f.reset(0.0)
    n_tau = round(f.tau_s / f.dt_s)
    ys = np.array([float(f.update(1.0)) for _ in range(2 * n_tau)])
    assert ys[n_tau - 1] == pytest.approx(1 - math.exp(-1), abs=5e-3)
    assert np.all(np.diff(ys) > 0) and ys[-1] < 1.0


def test_online_lowpass_matches_lfilter():
    """The recursion equals scipy's lfilter with b = [α], a = [1, α - 1] from the same start."""
    f = OnlineLowPass.from_config(LowPassConfig(cutoff_hz=2.0, sample_rate_hz=50.0))
    x = np.random.default_rng(2).normal(size=(200, 3))
    ys = np.array([f.update(xk) for xk in x])
    a = f.alpha
    expect, _ = scipy.signal.lfilter([a], [1.0, a - 1.0], x[1:], axis=0, zi=(1 - a) * x[:1])
    np.testing.assert_allclose(ys[0], x[0])  # first sample initialises the state
    np.testing.assert_allclose(ys[1:], expect, atol=1e-12)


def test_online_lowpass_validation():
    """Bad rates raise ConfigError; a sample of another shape or non-finite raises GeometryError."""
    for cutoff, dt in ((0.0, 0.01), (50.0, 0.01), (1.0, 0.0), (1.0, math.nan)):
        with pytest.raises(ConfigError):
            OnlineLowPass(cutoff, dt)
    f = OnlineLowPass(1.0, 0.01)
    assert f.value is None
    f.update(np.zeros(3))
    with pytest.raises(GeometryError, match="reset"):
        f.update(np.zeros(2))
    with pytest.raises(GeometryError):
        f.update(np.array([0.0, np.inf, 0.0]))
    f.reset()
    assert f.value is None
    np.testing.assert_array_equal(f.update(np.ones(2)), np.ones(2))
