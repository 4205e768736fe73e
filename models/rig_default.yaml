# Default rig: the twin's reading of the coil system, dish and camera of Guix et al.
# SI units throughout. Every number the paper does not give is a parameter here, chosen as
# documented, and identifiable from real sessions by `ufsmm-sim fit`.
schema_version: 1
name: default-rig

# Four electromagnets, two opposed pairs on the dish's x and y axes ("homemade Helmholtz
# coils", FACTS: the reading that gives 2D control of a soft magnet). Order: +x, -x, +y, -y.
# axis: unit vector along which a positive current's field points at the coil centre.
# Each coil = a thin-walled winding (turns, mean radius_m, length_m, centred at centre_m) on a
# soft-iron cylindrical core (core:), modelled as in ufsmm_sim/magnetics/core.py and the
# README ("Magnetics"): the core is uniformly magnetised, its field is that of a current sheet
# K = M on its mantle, M follows the winding's field averaged over the core through a
# Froehlich-Kennelly law with the core's demagnetising factor N_c, and saturates.
# gain: ONE calibration factor per coil on its whole field (winding + core); 1.0 = "as the
#   model predicts"; `ufsmm-sim fit` identifies it. The paper gives no coil data: the numbers
#   below are a design a lab could build that meets the paper's force and speed scales.
#
# Why these numbers (derived; tests/test_magnetics.py checks each):
#   * Force. The Ni body (300 x 555 x 100 um, Aharoni Ny = 0.122) saturates at ~75 mT along
#     its long axis (m_sat = V Ms = 8.08e-6 A m^2), and F = m . grad B, so the paper's ~50 uN
#     pushes need ~6 T/m with ~75 mT, or more gradient at less field. FACTS: a core in a
#     20 x 20 mm winding gives gain <= 1 + 1/N_c ~ 3.2 and ~3 uN; hence a long core (length
#     / diameter 4.8, N_c = 0.083) driven to ~1 T near the dish.
#   * Core: 25 mm diameter, 120 mm long, low-carbon steel (Froehlich-Kennelly mu0 Ms =
#     1.95 T, mu_r = 2000: ~1.4 T at 2 kA/m, ~1.9 T at 20 kA/m, within ~0.1 T of annealed
#     1010/1018 steel). Pole face 25 mm from the dish centre: the 35 mm dish (radius 17.5 mm)
#     and its wall fit between the four poles with 6.5 mm to spare.
#   * Winding: 3200 turns of 0.71 mm enamelled copper on a bobbin from radius 13.5 to
#     33.5 mm (mean 23.5 mm) over 90 mm, from 40 to 130 mm from the dish centre (centred on the
#     core): its outer radius (33.5 mm) stays inside the 40 mm where the neighbouring coils'
#     windings begin, so the four coils clear each other. About 20 ohm: 3 A (9600
#     ampere-turns) takes ~62 V and ~185 W per coil: intermittent duty with forced air; the
#     operating pulls (<= 1.5 A) take <= 50 W.
#   * At 3 A: winding field averaged over the core h_a I = 7.1e4 A/m, core M = 8.5e5 A/m
#     (1.06 T; the shape-limited response chi_eff = 11.97 is 99.4 % of 1/N_c = 12.04), core
#     dipole gain 4.00 (bound 1 + (12.5/23.5)^2 / N_c = 4.41). One coil gives 62 mT and
#     4.1 T/m at the dish centre; the allocation reaches 52 uN along each coil axis there
#     (one coil plus the transverse pair as a gradient pair), the force scale of the paper.
#   * Speed: over the camera view (7.9 x 6.3 mm) the largest pull of any current vector the
#     limits allow (per coil 3 A, supply 8 A), with the robot turned to its field, is 80 uN
#     (at the view's corners), i.e. <= 9.6 mm/s with the film drag below (<= 12 mm/s, the
#     paper tracker's bound; FACTS).
#   * Where the workspace ends: the camera view. Beyond it the pull grows towards the poles:
#     at most 97 uN (12.6 mm/s) 8 mm from the centre and 224 uN (29 mm/s, 262 mT) at the dish
#     wall, 7.5 mm short of a pole face; the wall stops the robot there, so there is no
#     runaway into the pole.
#   * Neglected (the "separable" model): the other coils' fields at a core, up to 9 % of its
#     own winding's drive from an adjacent coil at full current (5 % from the opposite one);
#     the cores' non-uniform magnetisation. The fitted gains absorb what is per-coil.
#   total_max_current_A = 8 (supply): two coils at full current plus 2 A spare.
coils:
  - {name: "+x", centre_m: [0.085, 0.0, 0.0],  axis: [1.0, 0.0, 0.0],  radius_m: 0.0235, length_m: 0.090, turns: 3200, max_current_A: 3.0, gain: 1.0, core: &core {radius_m: 0.0125, length_m: 0.120, offset_m: 0.0, saturation_T: 1.95, relative_permeability: 2000}}
  - {name: "-x", centre_m: [-0.085, 0.0, 0.0], axis: [-1.0, 0.0, 0.0], radius_m: 0.0235, length_m: 0.090, turns: 3200, max_current_A: 3.0, gain: 1.0, core: *core}
  - {name: "+y", centre_m: [0.0, 0.085, 0.0],  axis: [0.0, 1.0, 0.0],  radius_m: 0.0235, length_m: 0.090, turns: 3200, max_current_A: 3.0, gain: 1.0, core: *core}
  - {name: "-y", centre_m: [0.0, -0.085, 0.0], axis: [0.0, -1.0, 0.0], radius_m: 0.0235, length_m: 0.090, turns: 3200, max_current_A: 3.0, gain: 1.0, core: *core}
total_max_current_A: 8.0

dish:
  radius_m: 0.0175            # 35 mm petri dish
  liquid_depth_m: 0.003
  fluid_density_kg_m3: 998.0  # water, 20 C
  fluid_viscosity_Pa_s: 1.0e-3

substrate:
  # Thin-film (Couette) drag: a body lying on the dish floor shears the liquid film under
  # its footprint: F = mu * A / h * v, torque = mu * J / h * omega (J: polar area moment).
  # The gap h is unknown (surface roughness scale; `ufsmm-sim fit` identifies the drag).
  # It is chosen so that the coils' largest pull in the camera view (80 uN, above) moves the
  # robot at <= 12 mm/s, the bound the paper's tracker implies (FACTS), with margin: robot +
  # probe footprint A = 5.0e-7 m^2, mu A / h = 8.3e-3 N s/m at h = 60 nm, so 80 uN ->
  # 9.6 mm/s, 50 uN -> 6.0 mm/s, 30 uN -> 3.6 mm/s. (The earlier 0.2 um gave 2.5e-3 N s/m:
  # 11.8 mm/s at 30 uN, not the ~7 mm/s this comment used to say, and 32 mm/s at 80 uN.)
  film_gap_m: 6.0e-8
  friction: 0.4               # Coulomb, silicon / SU-8 on polystyrene in liquid (0.3-0.55)

camera:
  width_px: 1280              # e2v EV76C560, 1.3 MP
  height_px: 1024
  pixel_size_m: 6.17e-6       # at the sample (FACTS)
  fps: 40.0
  exposure_s: 0.004
  height_above_dish_m: 0.05

sim:
  timestep_s: 5.0e-4
