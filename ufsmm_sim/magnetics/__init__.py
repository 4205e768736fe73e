"""Coil fields and gradients, iron cores, the soft-magnet Ni body, force/torque, allocation.

Pure numpy/scipy, SI units at every boundary (m, A, A/m, T, T/m, A*m^2, N, N*m).

Layers, bottom to top (as in magpylib: vectorised functions below, objects above):

* :mod:`.loops` -- exact off-axis field of coaxial circular current loops (complete elliptic
  integrals) and Gauss-Legendre current sheets built from them.
* :mod:`.core` -- soft-iron cylindrical cores: the cylinder's demagnetising factor (Nagaoka),
  the Froehlich-Kennelly magnetisation law solved with the demagnetising field, the winding's
  field averaged over the core.
* :mod:`.coils` -- :class:`Coil` (winding + optional core + calibration ``gain``) and
  :class:`CoilSystem`: separable, saturating per-coil fields; exact field and gradient at
  points; per-ampere unit fields at given currents; the per-sheet basis.
* :mod:`.softmagnet` -- the nickel body as a uniformly magnetised soft-magnetic prism with
  Aharoni's shape anisotropy and energy-minimising saturation; force ``(m . grad) B`` and
  torque ``m x B``.
* :mod:`.allocation` -- inverse map: requested in-plane force at a pose -> coil currents.
* :mod:`.allocation_kernel` -- its compiled (Numba) forward model and Levenberg-Marquardt loop.
* :mod:`.fieldmap` -- the precomputed per-sheet field map the physics step reads (see
  "Speed" below).

Conventions: ``G[..., i, j] = dB_i / dx_j``. The robot heading ``theta`` rotates the body frame
from the dish frame about +z: body +x = ``(cos t, sin t)``, body +y = ``(-sin t, cos t)``.

Speed of the per-step magnetics (issue 18)
------------------------------------------
The exact field at one point costs ~0.2-0.6 ms (8 sheets of 16 loops, a 7-point gradient
stencil), the Python wrench a few us, while a 0.5 ms physics step of ``mj_step`` costs ~30 us
on a quiet core; the Python update every step (cached unit fields, extrapolated) cost 12-18 us
quiet, 30-50 us on the loaded machine (benchmarks/results/physics.md).
Options weighed:

* a MuJoCo engine plugin in C: the fastest per step, but it must be compiled on every user's
  machine against the installed MuJoCo's headers (a C toolchain at install time, one build
  per MuJoCo version) and plugin registration is process-global: rejected for a pure-Python
  package;
* MuJoCo's ``mjcb_*`` callbacks: process-global, and explicit under implicit integrators:
  rejected;
* what is done, in two parts:

  1. **A precomputed field map** (:class:`~ufsmm_sim.magnetics.fieldmap.FieldMap`): per
     sheet, ``B`` and the 5 independent components of the symmetric, traceless ``G`` (and
     their height derivatives) on a 0.5 mm grid in the Ni body's plane, built lazily in
     4 x 4 mm blocks from the exact model and shared between simulators of the same coil
     geometry (gains, limits and currents only set the sheets' amplitudes), each simulator
     reading it through its own cursor. Tensor-product
     cubic Lagrange interpolation on the 4 x 4 nodes around the point: error < 1e-4 of each
     sheet's ``|B|`` and ``|G|`` over the dish (measured < 1e-5; tested against the exact
     model at random points); ~5 us per evaluation on a quiet core.
  2. **The wrench held over sub-steps** (:class:`ufsmm_sim.sim.SimBackend`): evaluated once
     per hold of ``k <= 32`` steps at the predicted mid-point of the hold's path, while
     MuJoCo advances ``k`` steps natively. The aligning torque
     goes into MuJoCo as a yaw-joint stiffness and spring reference linearised at the
     mid-point heading, so the ``discrete`` integrator treats it implicitly and it follows
     the heading within the hold (the ~4 ms alignment needs no explicit resolution). ``k``
     keeps the evaluation pose within ``HOLD_POSITION_M`` (5 um) and ``HOLD_HEADING_RAD``
     (2 mrad) of the body's pose at every step of the hold, from the mean velocity of the
     previous hold (soft contacts make the instantaneous one chatter) and checked at its
     end: a hold that broke the bound is undone (``mj_setState``) and redone shorter.
     Error bound: ``|dF| <= |dF/dp| 5 um + |dF/dtheta| 2 mrad`` (plus the map's 1e-5),
     ~2e-3 of ``|F|`` for the median pull in the camera view (tests/test_physics.py
     checks it against the exact model at the true pose, step by step). Where the robot
     spends its time (pushing, holding, slow travel) a hold covers 10-32 steps and the
     magnetics cost ~1-3 us per step; while it turns fast, holds shrink to single steps,
     each evaluated at its mid-point. The loop over holds is compiled
     (:mod:`ufsmm_sim.hold_loop`, Numba, no GIL, MuJoCo's C ``mj_step`` called from it):
     a hold then costs ~1-2 us besides ``mj_step`` instead of ~30 us of Python, which is
     what a fast-turning robot pays ~37 times per 25 ms (random env actions).
"""

from ufsmm_sim.magnetics.allocation import allocate_currents, force_at
from ufsmm_sim.magnetics.coils import (
    DEFAULT_N_LOOPS,
    FD_STEP_M,
    Coil,
    CoilBasis,
    CoilSystem,
)
from ufsmm_sim.magnetics.core import (
    IronCore,
    core_magnetisation,
    cylinder_demag_factor,
    nagaoka_coefficient,
    winding_average_field_per_A,
)
from ufsmm_sim.magnetics.loops import MU0, loop_field, loop_field_cyl, sheet_nodes
from ufsmm_sim.magnetics.softmagnet import (
    NI_MS_A_M,
    SoftMagnet,
    demag_factors_box,
    magnetic_wrench,
    magnetic_wrench_planar,
    planar_wrench,
    rot_z,
)

__all__ = [
    "DEFAULT_N_LOOPS",
    "FD_STEP_M",
    "MU0",
    "NI_MS_A_M",
    "Coil",
    "CoilBasis",
    "CoilSystem",
    "IronCore",
    "SoftMagnet",
    "allocate_currents",
    "core_magnetisation",
    "cylinder_demag_factor",
    "demag_factors_box",
    "force_at",
    "loop_field",
    "loop_field_cyl",
    "magnetic_wrench",
    "magnetic_wrench_planar",
    "nagaoka_coefficient",
    "planar_wrench",
    "rot_z",
    "sheet_nodes",
    "winding_average_field_per_A",
]
