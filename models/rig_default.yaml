# Default rig: the twin's reading of the coil system, dish and camera of Guix et al.
# SI units throughout. Every number the paper does not give is a parameter here, chosen as
# documented, and identifiable from real sessions by `ufsmm-sim fit`.
schema_version: 1
name: default-rig

# Four coils, two opposed pairs on the dish's x and y axes ("homemade Helmholtz coils",
# FACTS: the reading that gives 2D control of a soft magnet). Order: +x, -x, +y, -y.
# axis: unit vector along which a positive current's field points at the coil centre.
# gain: multiplies the air-core field, standing in for a soft-iron core (linear, no core
# saturation). The paper gives no coil data; these numbers are chosen so that one coil at
# full current pulls the saturated default Ni body with about 60 uN at the dish centre
# (the experiments push with up to 50 uN), see README "Physics" and tests/test_magnetics.py.
coils:
  - {name: "+x", centre_m: [0.028, 0.0, 0.0],  axis: [1.0, 0.0, 0.0],  radius_m: 0.010, length_m: 0.020, turns: 600, max_current_A: 3.0, gain: 20.0}
  - {name: "-x", centre_m: [-0.028, 0.0, 0.0], axis: [-1.0, 0.0, 0.0], radius_m: 0.010, length_m: 0.020, turns: 600, max_current_A: 3.0, gain: 20.0}
  - {name: "+y", centre_m: [0.0, 0.028, 0.0],  axis: [0.0, 1.0, 0.0],  radius_m: 0.010, length_m: 0.020, turns: 600, max_current_A: 3.0, gain: 20.0}
  - {name: "-y", centre_m: [0.0, -0.028, 0.0], axis: [0.0, -1.0, 0.0], radius_m: 0.010, length_m: 0.020, turns: 600, max_current_A: 3.0, gain: 20.0}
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
