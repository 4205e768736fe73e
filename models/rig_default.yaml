# Default rig: the twin's reading of the coil system, dish and camera of Guix et al.
# SI units throughout. Every number the paper does not give is a parameter here, chosen as
# documented, and identifiable from real sessions by `ufsmm-sim fit`.
schema_version: 1
name: default-rig

# Four coils, two opposed pairs on the dish's x and y axes ("homemade Helmholtz coils",
# FACTS: the reading that gives 2D control of a soft magnet). Order: +x, -x, +y, -y.
# axis: unit vector along which a positive current's field points at the coil centre.
# gain: multiplies the air-core field, standing in for a soft-iron core (linear, no core
# saturation). The paper gives no coil data; the numbers are chosen (ufsmm_sim/magnetics.py,
# tests/test_magnetics.py) so that one coil at full current pulls the default Ni body with
# about 60 uN at the dish centre (the experiments push with up to 50 uN):
#   geometry: centre 28 mm from the dish centre, length 20 mm -> near face at 18 mm, just
#     outside the 17.5 mm dish radius; radius 10 mm.
#   air core on axis at the dish centre (finite solenoid, n = N / L, ends at z1 = 18 mm,
#     z2 = 38 mm):  B = mu0 n I / 2 (z2/sqrt(z2^2+a^2) - z1/sqrt(z1^2+a^2))
#     = 1.2566e-6 * 600/0.020 * 3 / 2 * (0.9671 - 0.8742) = 5.25 mT,
#     dB/dx = mu0 n I / 2 * a^2 ((z1^2+a^2)^-1.5 - (z2^2+a^2)^-1.5) = 0.553 T/m.
#   gain 14 (a core's apparent permeability; identifiable from data): 73.4 mT, 7.74 T/m.
#   Ni body 300 x 555 x 100 um, Aharoni demag factor along its long axis Ny = 0.122:
#     m = V B / (mu0 Ny) = 1.665e-11 * 0.0734 / (1.2566e-6 * 0.122) = 7.95e-6 A*m^2,
#     98 % of V Ms = 8.08e-6 (just below saturation), so F = m dB/dx = 61.5 uN.
#   The field gradient at the centre, 7.7 T/m per coil, is well above the paper's "> 0.5 T/m":
#   FACTS' force-scale check shows 0.5 T/m could not give the paper's 25-50 uN.
#   total_max_current_A = 8 (supply): two coils at full current plus 2 A spare.
coils:
  - {name: "+x", centre_m: [0.028, 0.0, 0.0],  axis: [1.0, 0.0, 0.0],  radius_m: 0.010, length_m: 0.020, turns: 600, max_current_A: 3.0, gain: 14.0}
  - {name: "-x", centre_m: [-0.028, 0.0, 0.0], axis: [-1.0, 0.0, 0.0], radius_m: 0.010, length_m: 0.020, turns: 600, max_current_A: 3.0, gain: 14.0}
  - {name: "+y", centre_m: [0.0, 0.028, 0.0],  axis: [0.0, 1.0, 0.0],  radius_m: 0.010, length_m: 0.020, turns: 600, max_current_A: 3.0, gain: 14.0}
  - {name: "-y", centre_m: [0.0, -0.028, 0.0], axis: [0.0, -1.0, 0.0], radius_m: 0.010, length_m: 0.020, turns: 600, max_current_A: 3.0, gain: 14.0}
total_max_current_A: 8.0

dish:
  radius_m: 0.0175            # 35 mm petri dish
  liquid_depth_m: 0.003
  fluid_density_kg_m3: 998.0  # water, 20 C
  fluid_viscosity_Pa_s: 1.0e-3

substrate:
  # Thin-film (Couette) drag: a body lying on the dish floor shears the liquid film under
  # its footprint: F = mu * A / h * v, torque = mu * J / h * omega (J: polar area moment).
  # The gap h is unknown (surface roughness scale); 0.2 um gives ~7 mm/s at 30 uN for the
  # robot. It is the parameter `film_gap_m` that twin-vs-real fitting identifies.
  film_gap_m: 2.0e-7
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
