/* Compile-time limits and board constants of the ufsmm coil driver. Every limit here is
 * reported to the host in HELLO, so the host never has to guess them. */
#ifndef UFSMM_CONFIG_H
#define UFSMM_CONFIG_H

#include <stdint.h>

#define FW_VERSION_MAJOR 1
#define FW_VERSION_MINOR 1 /* 1.1: GET_STATUS with a payload answers BAD_LENGTH */
#define FW_VERSION_PATCH 0

#define N_COILS 4
/* Per-coil and supply limits, mA: match models/rig_default.yaml (3.0 A per coil, 8.0 A total). */
#define COIL_LIMIT_MA 3000
#define TOTAL_LIMIT_MA 8000
/* Slew limit: 20 A/s = 20 mA per 1 ms tick, so 0 -> 3 A takes 150 ms. Coils are inductive;
 * a bounded dI/dt bounds the amplifier's flyback voltage and the force jerk on the robot. */
#define SLEW_MA_PER_S 20000UL
#define TICK_HZ 1000
#define SLEW_MA_PER_TICK ((int16_t)(SLEW_MA_PER_S / TICK_HZ))
/* Communication watchdog: no valid SET_CURRENTS for this long while armed -> fault. */
#define WATCHDOG_MS 200
/* Amplifier scaling: 100 % PWM duty commands this current (transconductance amplifier). */
#define PWM_FULLSCALE_MA 5000
/* I^2t: continuous rating per coil, mA; averaging time constant 2^I2T_SHIFT ms (8.2 s). */
#define I2T_RATING_MA 2000L
#define I2T_SHIFT 13

#define UART_BAUD 115200UL
#endif
