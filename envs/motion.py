r"""Motion primitives of the synthetic human: minimum-jerk reaches, strokes, tremor, a Kinect-like sensor.

Every function here is a small numpy kernel on positions in metres sampled at ``fps`` frames
per second; :mod:`envs.synthetic` composes them into actions and episodes. The shapes use
``T`` for frames.

Conventions
-----------
A primitive that moves the hand from ``start`` returns the ``T`` frames *after* ``start``:
frame ``k`` (0-based) is at time ``(k + 1) / fps`` and the last frame is where the motion ends.
So motions chain without a repeated frame: the next one starts at the previous one's last row.

References
----------
Flash, T. and Hogan, N. (1985). The coordination of arm movements: an experimentally confirmed
mathematical model. *J. Neuroscience* 5(7), 1688-1703 (minimum-jerk profile, via points).
Benedict, T. R. and Bordner, G. W. (1962). Synthesis of an optimal set of radar track-while-scan
smoothing equations. *IRE Trans. Automatic Control* 7(4) (the alpha-beta gain relation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "MOTIONS",
    "MotionKind",
    "alpha_beta_smooth",
    "ar1_noise",
    "curved_reach",
    "kinect_sensor",
    "minimum_jerk",
    "strokes",
    "tremor",
    "via_point",
]


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    r"""The minimum-jerk time scaling :math:`s(\tau) = 10\tau^3 - 15\tau^4 + 6\tau^5`.

    Parameters
    ----------
    tau : array
        Normalised time in [0, 1] (values outside are clipped).

    Returns
    -------
    s : array, same shape
        Path parameter from 0 to 1 with zero velocity and acceleration at both ends; its
        velocity is the bell-shaped profile of a human point-to-point reach.
    """
    tau = np.clip(np.asarray(tau, dtype=np.float64), 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def via_point(
    start: np.ndarray, target: np.ndarray, up: np.ndarray, curvature: float, side: float, lift: float
) -> np.ndarray:
    r"""The point a curved reach passes half-way: the chord's midpoint pushed sideways and up.

    .. math::
        v = \tfrac12 (a + b) + \sigma\,\kappa\,D\,\hat n + \ell\,\hat u, \qquad
        \hat n = \frac{\hat u \times (b - a)}{\lVert \hat u \times (b - a) \rVert}

    with start :math:`a`, target :math:`b`, chord length :math:`D`, curvature :math:`\kappa`
    (a fraction of :math:`D`), side :math:`\sigma = \pm 1` (which way the arc bends: the
    handedness-like difference between people) and lift :math:`\ell` along the up vector
    :math:`\hat u`.

    Parameters
    ----------
    start, target, up : arrays (3,)
        Metres; ``up`` need not be normalised.
    curvature : float
        Sideways offset of the via point as a fraction of the chord length.
    side : float
        +1 or -1 (any sign; its magnitude scales the offset).
    lift : float
        Metres along ``up``.

    Returns
    -------
    via : array (3,)

    Notes
    -----
    When the chord is (nearly) parallel to ``up`` the sideways direction is undefined and only the
    lift applies.
    """
    start = np.asarray(start, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    chord = target - start
    length = float(np.linalg.norm(chord))
    via = 0.5 * (start + target) + lift * up
    lateral = np.cross(up, chord)
    norm = float(np.linalg.norm(lateral))
    if length > 1e-9 and norm > 1e-6 * length:
        via = via + side * curvature * length * lateral / norm
    return via


def curved_reach(
    start: np.ndarray, target: np.ndarray, via: np.ndarray, frames: int, overshoot: float = 0.0
) -> np.ndarray:
    r"""A reach from ``start`` to ``target`` through ``via``, timed by the minimum-jerk profile.

    The path is the quadratic Bezier curve through ``via`` at its middle, traversed with the
    minimum-jerk parameter :math:`s(\tau)`; an overshoot adds a bump along the final heading:

    .. math::
        c = 2v - \tfrac12 (a + b), \quad
        p(\tau) = (1 - s)^2 a + 2 s (1 - s)\, c + s^2 b + o\,D\,\hat h\, g(\tau), \quad
        g(\tau) = \frac{\tau^6 (1 - \tau)^2}{\max_\tau \tau^6 (1-\tau)^2}

    where :math:`\hat h` is the curve's unit tangent at the target, :math:`D = \lVert b - a\rVert`
    and :math:`o` the overshoot fraction. :math:`g` peaks at :math:`\tau = 3/4` and is flat at
    :math:`\tau = 1`, so the hand goes past the target and settles back on it at rest.

    Parameters
    ----------
    start, target, via : arrays (3,)
        Metres.
    frames : int
        Number of frames T >= 1 (the motion's duration is ``frames / fps``).
    overshoot : float
        Fraction of the chord length by which the hand passes the target.

    Returns
    -------
    positions : array (T, 3)
        The frames after ``start``; the last one equals ``target``.
    """
    start = np.asarray(start, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    via = np.asarray(via, dtype=np.float64)
    tau = np.arange(1, frames + 1, dtype=np.float64) / frames  # (T,)
    s = minimum_jerk(tau)[:, None]  # (T, 1)
    control = 2.0 * via - 0.5 * (start + target)
    path = (1.0 - s) ** 2 * start + 2.0 * s * (1.0 - s) * control + s**2 * target  # (T, 3)
    if overshoot:
        heading = target - control
        norm = float(np.linalg.norm(heading))
        length = float(np.linalg.norm(target - start))
        if norm > 1e-9:
            bump = tau**6 * (1.0 - tau) ** 2 / (0.75**6 * 0.25**2)  # (T,), max 1 at tau = 3/4
            path = path + overshoot * length * bump[:, None] * (heading / norm)
    return path


def _taper(tau: np.ndarray, edge: float = 0.15) -> np.ndarray:
    """1 in the middle, rising and falling smoothly (minimum-jerk) over ``edge`` at each end."""
    return minimum_jerk(tau / edge) * minimum_jerk((1.0 - tau) / edge)


def strokes(
    frames: int,
    fps: float,
    frequency: float,
    amplitude: np.ndarray,
    harmonics: np.ndarray,
    phases: np.ndarray,
    rng: np.random.Generator,
    irregularity: float = 0.15,
) -> np.ndarray:
    r"""Small periodic hand motion (drawing, cutting, gluing, writing strokes), zero at both ends.

    .. math::
        \phi_t = 2\pi f t / \mathrm{fps} + \phi_0 + \textstyle\sum_{j \le t} \epsilon_j, \qquad
        x_{t,i} = e(\tau_t)\, A_i \sin(m_i \phi_t + \varphi_i)

    with one shared stroke phase :math:`\phi_t` whose rate wanders (random walk
    :math:`\epsilon_j \sim \mathcal N(0, (2\pi f\,\mathrm{irregularity}/\mathrm{fps})^2)`), per-axis
    amplitude :math:`A_i`, harmonic :math:`m_i` and phase :math:`\varphi_i` (e.g. equal phases
    draw straight strokes; a quarter-period between two axes draws circles), and the envelope
    :math:`e` that fades the strokes in and out over the first and last 15% of the motion.

    Parameters
    ----------
    frames : int
        T >= 1.
    fps : float
        Frames per second.
    frequency : float
        Strokes per second (Hz).
    amplitude, harmonics, phases : arrays (3,)
        Metres, integer multipliers of the stroke phase, radians.
    rng : numpy Generator
        Draws the start phase and the rate's random walk.
    irregularity : float
        Relative standard deviation of the stroke rate from frame to frame.

    Returns
    -------
    offsets : array (T, 3)
        Metres, to add to the hand's path; zero at the first and last frame.
    """
    tau = np.arange(1, frames + 1, dtype=np.float64) / frames  # (T,)
    rate = 2.0 * np.pi * frequency / fps
    wander = np.cumsum(rng.normal(0.0, rate * irregularity, size=frames))  # (T,)
    phase = rate * np.arange(1, frames + 1) + rng.uniform(0.0, 2.0 * np.pi) + wander  # (T,)
    wave = np.sin(phase[:, None] * np.asarray(harmonics)[None, :] + np.asarray(phases)[None, :])  # (T, 3)
    return _taper(tau)[:, None] * np.asarray(amplitude)[None, :] * wave


def tremor(frames: int, std: float, fps: float, rng: np.random.Generator, frequency: float = 6.0) -> np.ndarray:
    r"""Band-limited hand tremor: a stationary AR(2) resonator per axis, scaled to ``std``.

    .. math::
        x_t = 2 r \cos\omega\; x_{t-1} - r^2 x_{t-2} + e_t, \qquad \omega = 2\pi f/\mathrm{fps}, \; r = 0.9

    The output is rescaled by its theoretical stationary standard deviation, so each axis has
    standard deviation ``std``; the recursion is started from its stationary distribution by
    discarding a burn-in of 40 frames.

    Parameters
    ----------
    frames : int
        T >= 1.
    std : float
        Metres; 0 returns zeros.
    fps, frequency : float
        Sampling rate and tremor frequency in Hz (physiological tremor is 4-12 Hz; at 20 Hz a
        higher one would alias, so 6 Hz is the default).
    rng : numpy Generator

    Returns
    -------
    offsets : array (T, 3)
    """
    if std <= 0.0:
        return np.zeros((frames, 3))
    r, omega = 0.9, 2.0 * np.pi * frequency / fps
    a1, a2 = 2.0 * r * np.cos(omega), -(r**2)
    # Stationary variance of x_t = a1 x_{t-1} + a2 x_{t-2} + e_t with unit-variance e_t.
    variance = (1.0 - a2) / ((1.0 + a2) * ((1.0 - a2) ** 2 - a1**2))
    burn = 40
    noise = rng.normal(size=(frames + burn, 3))
    x = np.zeros((frames + burn, 3))
    for t in range(2, frames + burn):
        x[t] = a1 * x[t - 1] + a2 * x[t - 2] + noise[t]
    return x[burn:] * (std / np.sqrt(variance))


def ar1_noise(frames: int, std: float, correlation: float, rng: np.random.Generator) -> np.ndarray:
    r"""Stationary first-order autoregressive noise, 3 axes.

    .. math:: n_t = \rho\, n_{t-1} + \sqrt{1 - \rho^2}\,\sigma\,\epsilon_t, \qquad n_0 \sim \mathcal N(0, \sigma^2)

    Parameters
    ----------
    frames : int
    std : float
        :math:`\sigma`, the marginal standard deviation per axis (metres).
    correlation : float in [0, 1)
        :math:`\rho`, the frame-to-frame correlation (0 is white noise).
    rng : numpy Generator

    Returns
    -------
    noise : array (T, 3)
    """
    eps = rng.normal(size=(frames, 3))
    out = np.empty((frames, 3))
    if frames == 0:
        return out
    gain = np.sqrt(1.0 - correlation**2)
    out[0] = eps[0]
    for t in range(1, frames):
        out[t] = correlation * out[t - 1] + gain * eps[t]
    return out * std


def alpha_beta_smooth(measured: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    r"""Causal constant-velocity smoothing (the steady-state Kalman filter of a tracked joint).

    Per frame (unit time step):

    .. math::
        \hat x^-_t = \hat x_{t-1} + \hat v_{t-1}, \quad r_t = z_t - \hat x^-_t, \quad
        \hat x_t = \hat x^-_t + \alpha_t r_t, \quad \hat v_t = \hat v_{t-1} + \beta_t r_t, \quad
        \beta_t = \frac{\alpha_t^2}{2 - \alpha_t}

    The :math:`\beta` of Benedict and Bordner makes the filter the optimal steady-state tracker
    of a constant-velocity target; :math:`\alpha = 1` passes the measurements through unchanged,
    smaller :math:`\alpha` smooths more and lags more (like a Kinect's joint filter).

    Parameters
    ----------
    measured : array (T, 3)
        Measurements :math:`z_t`.
    alpha : array (T,)
        Gain in (0, 1] per frame.

    Returns
    -------
    smoothed : array (T, 3)
        :math:`\hat x_t`; the first row equals the first measurement.
    """
    measured = np.asarray(measured, dtype=np.float64)
    alpha = np.asarray(alpha, dtype=np.float64)
    beta = alpha**2 / (2.0 - alpha)
    out = np.empty_like(measured)
    if len(measured) == 0:
        return out
    x, v = measured[0].copy(), np.zeros(3)
    out[0] = x
    for t in range(1, len(measured)):
        prior = x + v
        residual = measured[t] - prior
        x = prior + alpha[t] * residual
        v = v + beta[t] * residual
        out[t] = x
    return out


def kinect_sensor(
    positions: np.ndarray,
    jitter: float,
    smoothing: float,
    rng: np.random.Generator,
    fps: float,
    *,
    correlation: float = 0.5,
    burst_rate: float = 0.05,
) -> np.ndarray:
    r"""What a Kinect-like skeleton tracker reports for a true wrist path.

    1. Jitter: AR(1) noise (:func:`ar1_noise`) of standard deviation ``jitter`` per axis.
    2. Smoothing: the alpha-beta filter (:func:`alpha_beta_smooth`) with gain
       :math:`\alpha = 1 - \mathrm{smoothing}`.
    3. Occasional heavier smoothing: bursts arriving at ``burst_rate`` per second, each 0.5-1.5 s
       long, in which the tracker "infers" the joint: the gain drops to 40% and the jitter doubles
       (the lag and wobble of a Kalman-smoothed Kinect that lost confidence).

    Parameters
    ----------
    positions : array (T, 3)
        True positions (metres).
    jitter : float
        Metres.
    smoothing : float in [0, 1)
        0 reports the noisy measurements unfiltered.
    rng : numpy Generator
    fps : float
    correlation : float
        Frame-to-frame correlation of the jitter.
    burst_rate : float
        Expected bursts per second (0 disables them).

    Returns
    -------
    reported : array (T, 3)
    """
    positions = np.asarray(positions, dtype=np.float64)
    frames = len(positions)
    scale = np.ones(frames)
    alpha = np.full(frames, 1.0 - smoothing)
    if burst_rate > 0.0 and frames:
        count = rng.poisson(burst_rate * frames / fps)
        for start in rng.integers(0, frames, size=count):
            length = round(rng.uniform(0.5, 1.5) * fps)
            alpha[start : start + length] *= 0.4
            scale[start : start + length] = 2.0
    measured = positions + ar1_noise(frames, jitter, correlation, rng) * scale[:, None]
    if np.all(alpha >= 1.0):
        return measured
    return alpha_beta_smooth(measured, np.clip(alpha, 1e-3, 1.0))


@dataclass(frozen=True)
class MotionKind:
    """Defaults of one kind of motion.

    ``reach`` motions (reach_and_take, bring_back) overshoot and take longer for longer
    distances (duration grows as the square root of the distance); the others drift from the
    hand's position to the action's target over a fixed duration with periodic strokes on top.
    ``harmonics`` and ``phases`` (per axis x, y, z) shape the strokes (see
    :func:`envs.motion.strokes`); ``amplitude_cm`` and ``frequency`` are defaults a layout may
    override; ``lift_cm`` is the default height of the path's via point.
    """

    reach: bool
    lift_cm: float = 0.0
    amplitude_cm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frequency: float = 0.0
    harmonics: tuple[int, int, int] = (1, 1, 1)
    phases: tuple[float, float, float] = (0.0, 0.0, 0.0)


MOTIONS: dict[str, MotionKind] = {
    # Reach for an item, lifting the hand over the table on the way.
    "reach_and_take": MotionKind(reach=True, lift_cm=4.0),
    # Carry the item back to the work area.
    "bring_back": MotionKind(reach=True, lift_cm=3.0),
    # Straight back-and-forth strokes: all axes in phase.
    "drawing": MotionKind(reach=False, amplitude_cm=(1.0, 0.1, 0.5), frequency=0.6),
    # Slow snips that turn the piece: y a quarter period behind x, z an eighth.
    "cutting": MotionKind(reach=False, amplitude_cm=(1.5, 1.5, 2.0), frequency=0.5, phases=(0.0, math.pi / 2, math.pi / 4)),
    # Small circles on the table (x and z in quadrature), pressing twice per circle (y).
    "gluing": MotionKind(reach=False, amplitude_cm=(1.6, 0.6, 1.2), frequency=2.0, harmonics=(1, 2, 1), phases=(0.0, 0.0, math.pi / 2)),
    # Letter loops: figure-of-eight (z at twice the rate of x).
    "writing": MotionKind(reach=False, amplitude_cm=(0.4, 0.05, 0.3), frequency=1.5, harmonics=(1, 1, 2), phases=(0.0, 0.0, math.pi / 2)),
    # Lift the piece over, press it on and smooth it down.
    "sticking": MotionKind(reach=False, lift_cm=8.0, amplitude_cm=(1.0, 1.0, 1.5), frequency=0.8, phases=(0.0, math.pi / 2, math.pi / 2)),
}
