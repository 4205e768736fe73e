"""The same calibration procedure run on the twin (``ufsmm-sim calibrate --twin``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ufsmm_sim.calibration.data import AXES


@dataclass(frozen=True)
class TwinPushSettings:
    """Schedule of the twin's probe calibration (one push per axis, x then y).

    As on the rig, the push is displacement-controlled: the micromanipulator steps the rigid
    probe's tip position and the FT-S1000 reads the force. In the twin the probe is a force
    servo on :meth:`ufsmm_sim.sim.SimBackend.apply_probe_force` (robot held, so only the
    spring deflects): at each tip position the probe force is iterated (secant steps, each
    followed by settling of the MuJoCo spring joint) until the end-effector sits at the tip,
    and the converged force is the reading. Nothing is computed from the catalog stiffness
    (it only seeds the servo's first step): the fitted K measures the MJCF spring and the knee
    its joint limit. Past the stop the probe pushes the end-effector into the frame. The
    twin's stop is a MuJoCo soft joint limit (``solreflimit``): its force is strongly
    nonlinear over the first ~0.2 um and then ~150-700 x K, a shape no probe resolves and which
    swamps the fitter's segment tests with forces of 100 x the range. The probe file therefore
    models the frame past the stop as a linear stiffness ``frame_stiffness_ratio`` x the
    end-effector's measured stiffness at the stop (force at the last contact point / its
    deflection), from the force measured at the stop, as the synthetic pushes of the tests do:
    the knee position (hence the range) comes from the twin, the post-knee slope from this
    documented model.

    Attributes
    ----------
    gap_m : float
        Probe travel before touching the end-effector (pre-contact segment, zero force).
    n_pre, n_contact, n_post : int
        Readings along the approach, in contact (uniform to the hard stop, half a step off
        both ends) and past the stop (same step).
    frame_stiffness_ratio : float
        Frame stiffness past the stop / the spring's (the model above).
    noise_fraction : float
        Gaussian noise (1 sigma) of the force reading, as a fraction of the range (the
        probe's noise; seeded by ``seed``). Noise-free readings make the fitter's segment
        tests degenerate (zero residuals), as no real probe is.
    tol_fraction : float
        Servo tolerance on the tip position, as a fraction of the contact step.
    settle_s : float
        Simulated time the spring settles after each force change.
    """

    gap_m: float = 20e-6
    n_pre: int = 8
    n_contact: int = 30
    n_post: int = 6
    frame_stiffness_ratio: float = 20.0
    noise_fraction: float = 1e-3
    tol_fraction: float = 1e-3
    settle_s: float = 0.05
    seed: int = 0


def _servo_probe(sim, i: int, target_m: float, f0: float, k_guess: float, s, tol: float):
    """Probe force along axis ``i`` (N, magnitude) that holds the deflection at
    ``target_m``; secant iteration from ``f0`` with slope ``k_guess``."""

    def deflect(f: float) -> float:
        v = np.zeros(2)
        v[i] = -f  # towards -axis: a push on the probe front reads fy > 0 (f = -K d)
        sim.apply_probe_force(v, hold_robot=True)
        sim.step(s.settle_s)
        return -float(sim.state().deflection_m[i])

    f, d = f0, deflect(f0)
    k = k_guess
    for _ in range(30):
        if abs(d - target_m) < tol:
            break
        f_new = max(0.0, f + k * (target_m - d))
        d_new = deflect(f_new)
        if abs(d_new - d) > 1e-3 * tol:
            k = max(k_guess * 0.1, (f_new - f) / (d_new - d))
        f, d = f_new, d_new
    return f, d


def twin_probe_data(sim, settings: TwinPushSettings | None = None) -> dict[str, np.ndarray]:
    """Run the probe pushes on a :class:`~ufsmm_sim.sim.SimBackend` (robot at rest, coils
    off). Returns SI arrays ``axis`` (str), ``displacement_m`` (probe tip position),
    ``force_N`` (probe reading), ``time_s``, in push order (x, then y), ready for
    :func:`probe_csv_from_arrays`."""
    s = settings or TwinPushSettings()
    rng = np.random.default_rng(s.seed)
    lim = np.asarray(sim.robot.deflection_limit_m, dtype=float)
    axes, disp, force, times = [], [], [], []
    sim.set_currents(np.zeros(sim.n_coils))
    for i, name in enumerate(AXES):
        rng_N = float(sim.robot.range_N[i])
        noise = s.noise_fraction * rng_N
        step = lim[i] / s.n_contact
        tol = s.tol_fraction * step
        for p in np.linspace(0.0, s.gap_m, s.n_pre, endpoint=False):
            axes.append(name)
            disp.append(p)
            force.append(rng.normal(0.0, noise))  # the probe touches nothing yet
            times.append(sim.state().t_s)
        f, k = 0.0, rng_N / lim[i]  # the servo's first guess only
        target = 0.0
        for j in range(s.n_contact):
            target = (j + 0.5) * step
            f, _ = _servo_probe(sim, i, target, f, k, s, tol)
            axes.append(name)
            disp.append(s.gap_m + target)
            force.append(f + rng.normal(0.0, noise))
            times.append(sim.state().t_s)
        f_stop = f * lim[i] / target  # measured spring force at the stop
        k_frame = s.frame_stiffness_ratio * f_stop / lim[i]
        for j in range(s.n_post):
            over = (j + 0.5) * step
            axes.append(name)
            disp.append(s.gap_m + lim[i] + over)
            force.append(f_stop + k_frame * over + rng.normal(0.0, noise))
            times.append(sim.state().t_s)
        sim.apply_probe_force((0.0, 0.0), hold_robot=True)
        sim.step(0.2)
    return {
        "axis": np.array(axes),
        "displacement_m": np.array(disp),
        "force_N": np.array(force),
        "time_s": np.array(times),
    }
