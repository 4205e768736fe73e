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
* :mod:`.fieldmap` -- the precomputed per-sheet field map the physics step reads (see
  "Speed" below).

Conventions: ``G[..., i, j] = dB_i / dx_j``. The robot heading ``theta`` rotates the body frame
from the dish frame about +z: body +x = ``(cos t, sin t)``, body +y = ``(-sin t, cos t)``.

Speed of the per-step magnetics (issue 18)
------------------------------------------
The exact field at one point costs ~0.3 ms (16 loops x 8 sheets x a 7-point stencil), the
Python wrench ~5 us, while a 0.5 ms physics step of ``mj_step`` costs ~30 us. Options weighed:

* a MuJoCo engine plugin in C: the fastest, but it must be compiled on every user's machine
  against the installed MuJoCo headers (a C toolchain at install time, a build per MuJoCo
  version), and plugin registration is process-global; rejected for a pure-Python package;
* MuJoCo's ``mjcb_*`` callbacks: process-global and explicit under implicit integrators;
  rejected;
* what is done: two parts.

  1. **A precomputed field map** (:class:`~ufsmm_sim.magnetics.fieldmap.FieldMap`): per
     sheet, ``B`` and the 5 independent components of the symmetric, traceless ``G`` on a
     regular grid in the Ni body's plane, built lazily in blocks from the exact model and
     shared between simulators of the same coil geometry (gains, limits and currents are not
     part of it: they only set the sheets' amplitudes). Tensor-product cubic Lagrange
     interpolation on the 4 x 4 nodes around the point; its error, ``O(h^4)``, is below
     1e-4 of each sheet's ``|B|`` and ``|G|`` over the dish (tested against the exact model at
     random points). Off-plane (the body rides a few um up or down on its contacts) the
     first-order Taylor term in ``z`` is added from the map's own in-plane derivatives
     (``dG_ij/dz = dG_iz/dx_j`` and ``dG_iz/dz = -(dG_ix/dx + dG_iy/dy)``: ``B`` is curl- and
     divergence-free).
  2. **Holding the wrench over sub-steps** (:class:`ufsmm_sim.sim.SimBackend`): the wrench is
     evaluated at the predicted mid-point of a hold of ``k`` steps and MuJoCo advances ``k``
     steps natively (``mj_step(m, d, nstep=k)``). The aligning torque goes into MuJoCo as a
     yaw-joint stiffness and spring reference linearised at the hold's start heading, so the
     ``discrete`` integrator treats it implicitly (the torque follows the heading within the
     hold; no ~2 ms explicit torque time scale to resolve). ``k`` is chosen so that at every
     step of the hold the pose the wrench was evaluated at lies within ``HOLD_POSITION_M``
     (10 um) and ``HOLD_HEADING_RAD`` (1 mrad) of the body's true pose, judged from the
     velocity at the hold's start and checked at its end (a hold that broke the bound is
     undone and redone shorter). The force error this allows is bounded by the field's
     derivatives: ``|dF| <= |dF/dp| 10 um + |dF/dtheta| 1 mrad``, about 1e-3 of ``|F|`` over
     the camera view for the default rig (tests/test_physics.py measures it along random
     runs against the exact model at the true pose).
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
