/*
 * A closed-loop flight of a generated quadcopter plant under its generated cascaded PID, the loop
 * a flight controller's hardware-in-the-loop simulator runs. One source for both builds:
 *   firmware  float, calling <model>_f32_* and <model>_pid_f32_* (Cortex-M4F, QEMU mps2-an386,
 *             with startup.c)
 *   host      double, calling <model>_* and <model>_pid_* (-DFLIGHT_DOUBLE)
 * The tests fly the same scenario in the simulator (derive.sim, in double) and compare both logs
 * with it. The model is chosen at build time: -DMODEL=table6_plus -DMODEL_UPPER=TABLE6_PLUS (the
 * Makefile derives both from MODEL). Every model with rotor-speed inputs works, base and real-world
 * (*_real); the layout and the options are read from its generated headers.
 *
 * Plant:      <model>_rk4 steps of PLANT_DT = 1 ms (1 kHz) with the inputs held over the step.
 * Controller: <model>_pid_step (derive/controllers/cascade.py) every CONTROL_EVERY = 2 plant steps
 *             (500 Hz, the rate its default gains are tuned for), its commands held in between:
 *             the gains of <model>_pid_defaults, the sample time k[dt] = 2 ms, and for models with
 *             motor limits (the real-world ones: parameters Omega_min, Omega_max) the command range
 *             Omega_low, Omega_high from the airframe; the base models keep the defaults, 0 and no
 *             top speed, as their plant has no limit.
 * Measurements: w by name, the position, velocity and attitude (Euler angles or the quaternion)
 *             from the state; the body rates from the gyroscope of <model>_h where the model has
 *             one (real-world models: gyro_x, gyro_y, gyro_z, the only outputs whose names the
 *             controller reads), noise-free, at the state and the inputs of the last step; else
 *             from the state (body rates, or the Euler rates of table6_* and nearhover_*).
 * Real-world models (rotor speeds are states Omega1..4 with a first-order lag):
 *             the commands are Omega*_cmd, the first inputs; the rotors start at hover speed; the
 *             wind inputs hold a constant wind (WIND_*, stated in the log header).
 * Scenario:   references Z, phi, theta and psi (has_Z, has_phi, has_theta, has_psi; no X or Y, so
 *             the position loop is off and the airframe drifts sideways when tilted): hover at 1 m
 *             altitude; at 0.5 s altitude step to 1.5 m; at 1 s yaw step to 10 deg; at 2 s roll
 *             step to 10 deg, back to 0 at 3 s; end at 4 s (FLIGHT_STEPS).
 * Log:        every 50 ms one line "t_ms X Y Z phi theta psi", positions in um and angles in
 *             urad as integers (NED: Z is down, altitude is -Z; quat_* angles are the ZYX Euler
 *             angles of the quaternion). Integers need neither printf nor double arithmetic,
 *             which newlib's printf of a float would pull into the firmware. Real-world models
 *             add, for the ROTOR_LOG_STEPS steps from the altitude step, one line per step
 *             "# rotors t_ms Omega1..4 Omega1_cmd..4_cmd" in urad/s: the rotor states at the
 *             start of the step and the commands held over it.
 * Estimator:  with -DFLIGHT_EKF (make ekf-run; real-world models with an IMU and motion capture)
 *             the controller flies on the generated EKF (<model>_ekf.h) instead of the state: every
 *             plant step the sensors read <model>_h with white noise (the MPU-6000's densities at
 *             1 kHz, from a seeded xorshift32 generator), the filter predicts over the step with the
 *             commands held (it knows no wind, so the flight has none) and fuses the IMU; every
 *             MOCAP_EVERY steps the motion capture (1 mm, a quaternion component 0.5e-3). The
 *             controller reads position, velocity and attitude from the estimate and the rates
 *             from the noisy gyroscope. The pass criteria are the true state's, as without it.
 * Exit:       0 when the flight met its targets, otherwise a FLIGHT_* status below.
 *
 * No heap, no globals; everything lives on main's stack.
 */
#define _POSIX_C_SOURCE 200112L /* write() under -std=c99 */

#include <math.h>
#include <string.h>
#include <unistd.h>

#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define STR_(a) #a
#define STR(a) STR_(a)

#define CONTROLLER_NAME CAT(MODEL, _pid)
#include STR(CONTROLLER_NAME.h) /* includes the plant's header, MODEL.h */
#ifdef FLIGHT_EKF
#include <stdint.h>
#define ESTIMATOR_NAME CAT(MODEL, _ekf)
#include STR(ESTIMATOR_NAME.h)
#endif

/* ---- precision: the one switch between the firmware and the host build ---- */

#ifdef FLIGHT_DOUBLE
typedef double real;
#define PRECISION "double"
#define R(literal) literal
#define PLANT(what) CAT(MODEL, CAT(_, what))
#define CONTROLLER(what) CAT(MODEL, CAT(_pid_, what))
#define EKF(what) CAT(MODEL, CAT(_ekf_, what))
#define EKF_GATE(group) CAT(MODEL_UPPER, CAT(_EKF_GATE_, group))
#define DEFAULT_PARAMS CAT(MODEL_UPPER, _DEFAULT_PARAMS)
#define SQRT sqrt
#define COS cos
#define ATAN2 atan2
#define ASIN asin
#define FABS fabs
#else
typedef float real;
#define PRECISION "float"
#define R(literal) CAT(literal, F)
#define PLANT(what) CAT(MODEL, CAT(_f32_, what))
#define CONTROLLER(what) CAT(MODEL, CAT(_pid_f32_, what))
#define EKF(what) CAT(MODEL, CAT(_ekf_f32_, what))
#define EKF_GATE(group) CAT(MODEL_UPPER, CAT(_EKF_F32_GATE_, group))
#define DEFAULT_PARAMS CAT(MODEL_UPPER, _DEFAULT_PARAMS_F32)
#define SQRT sqrtf
#define COS cosf
#define ATAN2 atan2f
#define ASIN asinf
#define FABS fabsf
#endif

/* ---- the model's layout, from its generated index macros ---- */

#define NX CAT(MODEL_UPPER, _NX)
#define NU CAT(MODEL_UPPER, _NU)
#define NP CAT(MODEL_UPPER, _NP)
#define NY CAT(MODEL_UPPER, _NY)
#define NROTORS CAT(MODEL_UPPER, _NROTORS)
#define IX(state) CAT(MODEL_UPPER, CAT(_X_, state))
#define IU(input) CAT(MODEL_UPPER, CAT(_U_, input))
#define IP(param) CAT(MODEL_UPPER, CAT(_P_, param))
#define IY(output) CAT(MODEL_UPPER, CAT(_Y_, output))
/* the controller's */
#define NZ CAT(MODEL_UPPER, _PID_NZ)
#define NW CAT(MODEL_UPPER, _PID_NW)
#define NK CAT(MODEL_UPPER, _PID_NK)
#define NCMD CAT(MODEL_UPPER, _PID_NCMD)
#define IW(input) CAT(MODEL_UPPER, CAT(_PID_W_, input))
#define IK(param) CAT(MODEL_UPPER, CAT(_PID_K_, param))

/* In #if an identifier that is not a macro evaluates to 0 (C99 6.10.1) and none of these
 * indices is 0, so `#if IX(QW)` reads "the model has a state QW". (GYRO_Z follows GYRO_X and
 * GYRO_Y, so it is never 0 either.) */
#if IX(QW)
#define ATTITUDE_QUATERNION 1 /* quat_*: qw, qx, qy, qz */
#else
#define ATTITUDE_QUATERNION 0 /* table6_*, nearhover_*, rigid_*: ZYX Euler angles */
#endif
#if IU(THROTTLE2)
#error "flight.c feeds a rotor-speed controller; a DC-motor model's reads V_batt and the measured rotor speeds, and its hover needs the motor currents trimmed"
#endif
#if NCMD != NROTORS
#error "flight.c expects one command per rotor, the plant's first inputs"
#endif
#ifdef FLIGHT_EKF
#define NE CAT(MODEL_UPPER, _EKF_NE)
#define NY_IMU CAT(MODEL_UPPER, _EKF_NY_IMU)
#define NY_MOCAP CAT(MODEL_UPPER, _EKF_NY_MOCAP)
#define NR_MOCAP CAT(MODEL_UPPER, _EKF_NR_MOCAP)
#if !IY(GYRO_Z) || !IY(MOCAP_Z)
#error "FLIGHT_EKF needs a model with an IMU and motion capture (the *_real models)"
#endif
#endif
#if IX(OMEGA1)
#define ROTOR_STATES 1 /* *_real: the first NROTORS inputs are commands, Omega1..4 lag them */
#if IX(OMEGA4) - IX(OMEGA1) != NROTORS - 1
#error "flight.c expects the rotor-speed states Omega1..Omega4 next to each other"
#endif
#else
#define ROTOR_STATES 0 /* the first NROTORS inputs are the rotor speeds themselves */
#endif
#if IP(OMEGA_MAX)
#define MOTOR_LIMITS 1 /* parameters Omega_min, Omega_max: the plant clips its commands to them */
#else
#define MOTOR_LIMITS 0
#endif
#if IU(WIND_X)
#define WIND 1 /* inputs wind_X, wind_Y, wind_Z (m/s, world frame) */
#else
#define WIND 0
#endif
#if IY(GYRO_Z)
#define GYRO 1 /* outputs gyro_x, gyro_y, gyro_z of <model>_h: body rates plus bias */
#else
#define GYRO 0
#endif
/* w holds the measurements first, then the references from X_ref on: measure() below fills
 * position, velocity, attitude and rates, so a controller that reads anything else stops here. */
#if IW(X_REF) != 6 + (ATTITUDE_QUATERNION ? 4 : 3) + 3
#error "the model's controller reads measurements flight.c does not feed"
#endif

/* ---- the flight ---- */

#define PLANT_DT R(0.001)    /* s, plant step */
#define CONTROL_EVERY 2L     /* plant steps per controller sample: 500 Hz */
#ifndef FLIGHT_STEPS
#define FLIGHT_STEPS 4000L /* 4 s */
#endif
#define LOG_EVERY 50L     /* steps: one log line per 50 ms */
#define ALT_STEP_AT 500L  /* step index of the altitude step */
#define YAW_STEP_AT 1000L /* step index of the yaw step */
#define ROLL_ON_AT 2000L  /* step index of the roll step ... */
#define ROLL_OFF_AT 3000L /* ... and of its end */
#define ALT_START R(1.0)  /* m */
#define ALT_END R(1.5)    /* m */
#define YAW_STEP R(0.174532925)  /* rad, 10 deg */
#define ROLL_STEP R(0.174532925) /* rad, 10 deg */
/* The constant wind of models with wind inputs, m/s in the world frame (NED): a breeze from the
 * south, blowing north. Plain literals, so that the log header can print them (STR). */
#ifdef FLIGHT_EKF
#define WIND_NORTH 0.0 /* the filter models no wind */
#else
#define WIND_NORTH 2.0
#endif
#define WIND_EAST 0.0
#define WIND_DOWN 0.0
#define ROTOR_LOG_STEPS 10L /* real-world models: steps logged from the altitude step on */

/* Pass criteria, checked at the end. */
#define ALT_TOLERANCE R(0.01)        /* m, final altitude error */
#define ANGLE_TOLERANCE R(0.00872665) /* rad (0.5 deg), final roll, pitch and yaw error */
#define ROLL_REACHED R(0.9)          /* fraction of ROLL_STEP the roll must reach during the step */

/* 1 and 2 are left to QEMU's and make's own failures. */
enum flight_status {
    FLIGHT_OK = 0,
    FLIGHT_NOT_FINITE = 3,   /* a state became NaN or Inf */
    FLIGHT_ATTITUDE_OFF = 4, /* the roll or yaw step was not followed, or did not settle */
    FLIGHT_ALTITUDE_OFF = 5, /* the altitude step was not followed */
};

#ifdef FLIGHT_EKF
#define MOCAP_EVERY 20L /* plant steps per motion-capture fix: 50 Hz */
/* The sensors' white noise, one sample's sigma: the MPU-6000's densities (0.005 deg/s/sqrt(Hz),
 * 400 ug/sqrt(Hz)) at 1 kHz; the motion capture's as derive.sim.sensors' "assumed" preset. */
#define GYRO_SIGMA R(0.0027596)  /* rad/s */
#define ACCEL_SIGMA R(0.1240446) /* m/s^2 */
#define MOCAP_POSITION_SIGMA R(0.001) /* m */
#define MOCAP_QUATERNION_SIGMA R(0.0005) /* each component; the rotation vector's is twice it */

/* xorshift32 (Marsaglia 2003): the sensors' noise, the same on the host and the target. */
static real uniform(uint32_t *state)
{
    uint32_t v = *state;
    v ^= v << 13;
    v ^= v >> 17;
    v ^= v << 5;
    *state = v;
    return (real)(v >> 8) * R(5.9604645e-08); /* [0, 1): 24 bits times 2^-24 */
}

/* A standard normal's stand-in: the sum of four uniforms, centred and scaled to variance 1. */
static real normal(uint32_t *state)
{
    const real sum = uniform(state) + uniform(state) + uniform(state) + uniform(state);
    return (sum - R(2.0)) * R(1.7320508);
}
#endif

/* ZYX Euler angles (rad) of the state, whatever its attitude: for the log and the pass criteria. */
struct angles {
    real phi, theta, psi;
};

static struct angles angles_of(const real x[NX])
{
    struct angles a;
#if ATTITUDE_QUATERNION
    const real qw = x[IX(QW)], qx = x[IX(QX)], qy = x[IX(QY)], qz = x[IX(QZ)];
    const real sin_theta = R(2.0) * (qw * qy - qz * qx);
    a.phi = ATAN2(R(2.0) * (qw * qx + qy * qz), R(1.0) - R(2.0) * (qx * qx + qy * qy));
    a.theta = ASIN(sin_theta > R(1.0) ? R(1.0) : (sin_theta < -R(1.0) ? -R(1.0) : sin_theta));
    a.psi = ATAN2(R(2.0) * (qw * qz + qx * qy), R(1.0) - R(2.0) * (qy * qy + qz * qz));
#else
    a.phi = x[IX(PHI)];
    a.theta = x[IX(THETA)];
    a.psi = x[IX(PSI)];
#endif
    return a;
}

/* The controller's measurements, w's entries before the references, each by the name of the
 * state or sensor output it is: the state's position, velocity and attitude (a real one would
 * estimate them from motion capture and the accelerometer); the gyroscope of <model>_h where the
 * model has one (real firmware closes its rate loop on the gyro), else the state's rates.
 * u: the inputs of the last step (h may read the wind). */
static void measure(const real x[NX], const real u[NU], const real p[NP], real w[NW], const real gyro[3])
{
    w[IW(X)] = x[IX(X)];
    w[IW(Y)] = x[IX(Y)];
    w[IW(Z)] = x[IX(Z)];
    w[IW(X_DOT)] = x[IX(X_DOT)];
    w[IW(Y_DOT)] = x[IX(Y_DOT)];
    w[IW(Z_DOT)] = x[IX(Z_DOT)];
#if ATTITUDE_QUATERNION
    w[IW(QW)] = x[IX(QW)];
    w[IW(QX)] = x[IX(QX)];
    w[IW(QY)] = x[IX(QY)];
    w[IW(QZ)] = x[IX(QZ)];
#else
    w[IW(PHI)] = x[IX(PHI)];
    w[IW(THETA)] = x[IX(THETA)];
    w[IW(PSI)] = x[IX(PSI)];
#endif
#if GYRO
    real y[NY];
    PLANT(h)(x, u, p, y);
    w[IW(GYRO_X)] = gyro != NULL ? gyro[0] : y[IY(GYRO_X)];
    w[IW(GYRO_Y)] = gyro != NULL ? gyro[1] : y[IY(GYRO_Y)];
    w[IW(GYRO_Z)] = gyro != NULL ? gyro[2] : y[IY(GYRO_Z)];
#else
    (void)gyro;
    (void)u;
    (void)p;
#if IX(P)
    w[IW(P)] = x[IX(P)]; /* rigid_*, quat_*: body rates */
    w[IW(Q)] = x[IX(Q)];
    w[IW(R)] = x[IX(R)];
#else
    w[IW(PHI_DOT)] = x[IX(PHI_DOT)]; /* table6_*, nearhover_*: Euler rates stand in for body rates */
    w[IW(THETA_DOT)] = x[IX(THETA_DOT)];
    w[IW(PSI_DOT)] = x[IX(PSI_DOT)];
#endif
#endif
}

/* The references of the scenario at plant step s, w's entries from X_ref on: Z, phi, theta and psi
 * are given (has_* = 1), X, Y and the yaw rate are not. */
static void reference(long s, real w[NW])
{
    w[IW(X_REF)] = R(0.0);
    w[IW(Y_REF)] = R(0.0);
    w[IW(Z_REF)] = s < ALT_STEP_AT ? -ALT_START : -ALT_END; /* NED: Z = -altitude */
    w[IW(PHI_REF)] = (s >= ROLL_ON_AT && s < ROLL_OFF_AT) ? ROLL_STEP : R(0.0);
    w[IW(THETA_REF)] = R(0.0);
    w[IW(PSI_REF)] = s < YAW_STEP_AT ? R(0.0) : YAW_STEP;
    w[IW(PSI_RATE_REF)] = R(0.0);
    w[IW(HAS_X)] = R(0.0);
    w[IW(HAS_Y)] = R(0.0);
    w[IW(HAS_Z)] = R(1.0);
    w[IW(HAS_PHI)] = R(1.0);
    w[IW(HAS_THETA)] = R(1.0);
    w[IW(HAS_PSI)] = R(1.0);
    w[IW(HAS_PSI_RATE)] = R(0.0);
}

/* ---- output: integers only ---- */

static void put(const char *text)
{
    (void)write(1, text, strlen(text));
}

/* Append the decimal digits of v to out; returns the new end. */
static char *append_long(char *out, long v)
{
    char digits[24];
    int n = 0;
    unsigned long magnitude = v < 0 ? 0UL - (unsigned long)v : (unsigned long)v;
    do {
        digits[n++] = (char)('0' + (int)(magnitude % 10UL));
        magnitude /= 10UL;
    } while (magnitude != 0UL);
    if (v < 0) {
        *out++ = '-';
    }
    while (n > 0) {
        *out++ = digits[--n];
    }
    return out;
}

/* Append v (m or rad) in micro-units, rounded; "nan" or "big" where no long holds it. */
static char *append_micro(char *out, real v)
{
    /* long is 32 bits on the target: at most 2147 m or rad in micro-units. Converting NaN or a
     * value out of range to long would be undefined behaviour. */
    if (!(FABS(v) < R(2000.0))) {
        memcpy(out, isnan(v) ? "nan" : "big", 3);
        return out + 3;
    }
    const real scaled = v * R(1.0e6);
    return append_long(out, (long)(scaled >= R(0.0) ? scaled + R(0.5) : scaled - R(0.5)));
}

static void log_state(long k, const real x[NX])
{
    const struct angles a = angles_of(x);
    const real values[6] = {x[IX(X)], x[IX(Y)], x[IX(Z)], a.phi, a.theta, a.psi};
    char line[128];
    char *end = append_long(line, k); /* t in ms: PLANT_DT is 1 ms */
    for (int i = 0; i < 6; ++i) {
        *end++ = ' ';
        end = append_micro(end, values[i]);
    }
    *end++ = '\n';
    *end = '\0';
    put(line);
}

#if ROTOR_STATES
/* "# rotors t_ms Omega1..4 Omega1_cmd..4_cmd": the rotor states of x and the commands of u. */
static void log_rotors(long k, const real x[NX], const real u[NU])
{
    char line[192] = "# rotors ";
    char *end = append_long(line + strlen(line), k);
    for (int i = 0; i < 2 * NROTORS; ++i) {
        *end++ = ' ';
        end = append_micro(end, i < NROTORS ? x[IX(OMEGA1) + i] : u[i - NROTORS]);
    }
    *end++ = '\n';
    *end = '\0';
    put(line);
}
#endif

static int finite_state(const real x[NX])
{
    for (int i = 0; i < NX; ++i) {
        if (!isfinite(x[i])) {
            return 0;
        }
    }
    return 1;
}

int main(void)
{
    const real p[NP] = DEFAULT_PARAMS;
    real x[NX] = {0};
    x[IX(Z)] = -ALT_START;
#if ATTITUDE_QUATERNION
    x[IX(QW)] = R(1.0);
#endif
    /* The first NROTORS inputs are the controller's commands (rotor speeds or their commands);
     * the mixer and the dynamics read them there. */
    real u[NU] = {0};
#if ROTOR_STATES
    /* hover speed, commanded and reached: the square roots of the weight's allocation */
    const real weight[4] = {p[IP(M)] * p[IP(G)], R(0.0), R(0.0), R(0.0)};
    real omega_sq[NROTORS];
    PLANT(allocate)(weight, p, omega_sq);
    for (int i = 0; i < NROTORS; ++i) {
        u[i] = SQRT(omega_sq[i]);
        x[IX(OMEGA1) + i] = u[i];
    }
#endif
#if WIND
    u[IU(WIND_X)] = R(WIND_NORTH);
    u[IU(WIND_Y)] = R(WIND_EAST);
    u[IU(WIND_Z)] = R(WIND_DOWN);
#endif
    real z[NZ], k[NK], w[NW];
    CONTROLLER(init)(z);
    CONTROLLER(defaults)(k);
    k[IK(DT)] = (real)CONTROL_EVERY * PLANT_DT;
#if MOTOR_LIMITS
    k[IK(OMEGA_LOW)] = p[IP(OMEGA_MIN)];
    k[IK(OMEGA_HIGH)] = p[IP(OMEGA_MAX)];
#endif

    put("# flight " STR(MODEL) " " PRECISION ": dt 1 ms, " STR(MODEL) "_pid every 2 ms, log every 50 ms\n");
#if WIND
    put("# wind " STR(WIND_NORTH) " " STR(WIND_EAST) " " STR(WIND_DOWN)
        " m/s (world X, Y, Z), constant\n");
#endif
#if ROTOR_STATES
    put("# rotors t_ms Omega1..4_urad/s Omega1_cmd..4_cmd_urad/s: steps after the altitude step\n");
#endif
    put("# t_ms X_um Y_um Z_um phi_urad theta_urad psi_urad\n");
#ifdef FLIGHT_EKF
    put("# estimator " STR(MODEL) "_ekf: IMU every step, motion capture every 20 steps\n");
    real x_hat[NX], P[NE * NE], x_prior[NX], P_prior[NE * NE], Q[NE * NE];
    real r_imu[NY_IMU], r_mocap[NR_MOCAP], u_filter[NU], y[NY], nis = R(0.0);
    real gyro[3];
    uint32_t noise = 2463534242U;
    long rejected = 0;
    memcpy(x_hat, x, sizeof x_hat);
    for (int i = 0; i < NE * NE; ++i) {
        P[i] = R(0.0);
        Q[i] = R(0.0);
    }
    for (int i = 0; i < NE; ++i) { /* 1-sigma: 5 cm, 0.05 rad, 0.1 m/s, 0.05 rad/s, 5 rad/s; Q per 1 ms step */
        const real sigma = i < 6 ? R(0.05) : (i < 9 ? R(0.1) : (i < 12 ? R(0.05) : R(5.0)));
        const real density = i < 6 ? R(0.01) : (i < 9 ? R(0.1) : (i < 12 ? R(0.2) : R(5.0)));
        P[i * NE + i] = sigma * sigma;
        Q[i * NE + i] = density * density * PLANT_DT;
    }
    for (int i = 0; i < NY_IMU; ++i) {
        r_imu[i] = i < 3 ? GYRO_SIGMA * GYRO_SIGMA : ACCEL_SIGMA * ACCEL_SIGMA;
    }
    for (int i = 0; i < NR_MOCAP; ++i) {
        const real sigma = i < 3 ? MOCAP_POSITION_SIGMA : R(2.0) * MOCAP_QUATERNION_SIGMA;
        r_mocap[i] = sigma * sigma;
    }
    memcpy(u_filter, u, sizeof u_filter);
#endif
    enum flight_status status = FLIGHT_OK;
    real peak_roll = R(0.0);
    for (long s = 0;; ++s) {
        if (s % LOG_EVERY == 0) {
            log_state(s, x);
        }
        if (!finite_state(x)) {
            status = FLIGHT_NOT_FINITE;
            break;
        }
        if (s == FLIGHT_STEPS) {
            break;
        }
#ifdef FLIGHT_EKF
        /* the sensors at the state the last step reached, then the filter over that step */
        PLANT(h)(x, u, p, y);
        for (int i = 0; i < 3; ++i) {
            y[IY(GYRO_X) + i] += GYRO_SIGMA * normal(&noise);
            y[IY(ACCEL_X) + i] += ACCEL_SIGMA * normal(&noise);
            gyro[i] = y[IY(GYRO_X) + i];
        }
        if (s > 0) {
            EKF(predict)(x_hat, P, u_filter, p, PLANT_DT, Q, x_prior, P_prior);
            EKF(update_imu)(x_prior, P_prior, u_filter, &y[IY(GYRO_X)], p, r_imu, x_hat, P, &nis);
            rejected += nis > EKF_GATE(IMU) ? 1L : 0L;
        }
        if (s % MOCAP_EVERY == 0) {
            real fix[NY_MOCAP];
            for (int i = 0; i < NY_MOCAP; ++i) {
                fix[i] = y[IY(MOCAP_X) + i] + (i < 3 ? MOCAP_POSITION_SIGMA : MOCAP_QUATERNION_SIGMA) * normal(&noise);
            }
            memcpy(x_prior, x_hat, sizeof x_prior);
            memcpy(P_prior, P, sizeof P_prior);
            EKF(update_mocap)(x_prior, P_prior, u_filter, fix, p, r_mocap, x_hat, P, &nis);
            rejected += nis > EKF_GATE(MOCAP) ? 1L : 0L;
        }
#endif
        if (s % CONTROL_EVERY == 0) {
#ifdef FLIGHT_EKF
            measure(x_hat, u, p, w, gyro);
#else
            measure(x, u, p, w, NULL);
#endif
            reference(s, w);
            CONTROLLER(step)(z, w, k, p, z, u); /* z_next may be z; commands: u's first NCMD */
        }
#if ROTOR_STATES
        if (s >= ALT_STEP_AT && s < ALT_STEP_AT + ROTOR_LOG_STEPS) {
            log_rotors(s, x, u);
        }
#endif
#ifdef FLIGHT_EKF
        memcpy(u_filter, u, NROTORS * sizeof u[0]); /* the commands; the filter's wind stays 0 */
#endif
        PLANT(rk4)(x, u, p, PLANT_DT, x); /* x_next may be x */
        const real phi = angles_of(x).phi;
        peak_roll = phi > peak_roll ? phi : peak_roll;
    }

    if (status == FLIGHT_OK) {
        const struct angles a = angles_of(x);
        if (!(FABS(-x[IX(Z)] - ALT_END) < ALT_TOLERANCE)) {
            status = FLIGHT_ALTITUDE_OFF;
        } else if (!(peak_roll > ROLL_REACHED * ROLL_STEP && FABS(a.phi) < ANGLE_TOLERANCE &&
                     FABS(a.theta) < ANGLE_TOLERANCE && FABS(a.psi - YAW_STEP) < ANGLE_TOLERANCE)) {
            status = FLIGHT_ATTITUDE_OFF;
        }
    }
#ifdef FLIGHT_EKF
    {
        char report[64] = "# rejected ";
        *append_long(report + strlen(report), rejected) = '\0';
        put(report);
        put("\n");
    }
#endif
    char line[32] = "# status ";
    *append_long(line + strlen(line), (long)status) = '\0';
    put(line);
    put("\n");
    return (int)status;
}
