# Robot catalog: the seven uFSMMs of Table I of Guix et al. (shared/seed), as data.
#
# kx/ky: calibrated spring stiffness (N/m), slope of force vs deflection (Fig. 4c).
# range_*: sensing range (uN): the force at which the deflected spring touches the frame.
#   The twin turns it into a hard stop at deflection = range / K per axis.
# res_*: the *published* resolution (uN), kept only so tests can check the derived
#   resolution (K x 6.17 um, one camera pixel) against it; code uses the derived value.
# spring_colour: PDMS dye (10:1 red = stiffer, 16.7:1 blue = softer; darker = more dye).
# end_effector: which of the three probe designs the robot carries (Sec. II); the table
#   does not say, the experiments push with a flat-fronted T probe, so all default to it.
schema_version: 1
pixel_size_um: 6.17
robots:
  1: {spring_colour: light_red, kx_N_per_m: 0.220, ky_N_per_m: 0.369, range_x_uN: 11, range_y_uN: 60,  res_x_uN: 1.36, res_y_uN: 2.28, end_effector: t_bar}
  2: {spring_colour: light_red, kx_N_per_m: 0.652, ky_N_per_m: 0.526, range_x_uN: 61, range_y_uN: 110, res_x_uN: 4.02, res_y_uN: 3.24, end_effector: t_bar}
  3: {spring_colour: dark_red,  kx_N_per_m: 0.059, ky_N_per_m: 0.047, range_x_uN: 4,  range_y_uN: 10,  res_x_uN: 0.36, res_y_uN: 0.29, end_effector: t_bar}
  4: {spring_colour: dark_red,  kx_N_per_m: 0.062, ky_N_per_m: 0.186, range_x_uN: 8,  range_y_uN: 31,  res_x_uN: 0.38, res_y_uN: 1.15, end_effector: t_bar}
  5: {spring_colour: dark_red,  kx_N_per_m: 0.131, ky_N_per_m: 0.196, range_x_uN: 16, range_y_uN: 44,  res_x_uN: 0.81, res_y_uN: 1.21, end_effector: t_bar}
  6: {spring_colour: light_blue, kx_N_per_m: 0.164, ky_N_per_m: 0.215, range_x_uN: 13, range_y_uN: 25, res_x_uN: 1.01, res_y_uN: 1.33, end_effector: t_bar}
  7: {spring_colour: dark_blue, kx_N_per_m: 0.087, ky_N_per_m: 0.171, range_x_uN: 13, range_y_uN: 26,  res_x_uN: 0.53, res_y_uN: 1.05, end_effector: t_bar}
