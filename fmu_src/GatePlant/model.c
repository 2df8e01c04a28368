/* GatePlant: sliding gate leaf, two-mass drivetrain, speed-controlled drive, sensors, obstacle.
 *
 * Equations (linear frame, see docs/plant.md):
 *   m_m dv_m/dt = eta K_t i / tau - b_m f v_m - F_s           (motor, reflected mass J_m/tau^2)
 *   m_l dv_l/dt = F_s - F_roll(x_l, v_l) - b_l f v_l - F_c + F_w - F_d + F_e   (leaf)
 *   F_s = k_d (x_m - x_l) + d_d (v_m - v_l)                     (drivetrain compliance)
 *   F_roll = (mu m_l g f (1 + r sin(2 pi x_l / lambda)) + F_guide) S(v_l) tanh(v_l / v_c)
 *   di/dt = (sat(i_applied) - i) / T_current                    (inner current loop)
 * with f the per-closing friction factor, F_c the obstacle's contact force, F_w the external force
 * (F_external plus the wind and the gusts, + closing), F_d the drag zone's force against the
 * motion, F_e the end stops', S the Stribeck factor and sat the supply's limit
 * (V_supply -+ K_t omega_m) / R_winding. A leaf at rest under a net force below the breakaway
 * is stuck, and the brake holds the motor once the drive is off (stick_or_slip).
 * The controller and the sensors run at Ts; the integration is RK4 at Ts / 10.
 */
#include <math.h>
#include <stdio.h>

#include "fmu.h"

#define GRAVITY 9.80665 /* m/s2, standard gravity */
#define TWO_PI 6.283185307179586
#define MAX_SUBSTEPS_PER_CALL 10000000LL /* refuse steps that would hang the host */
#define MAX_FAULT_TIME 1e6                /* s, bound of the fault timing parameters */
/* The gusts' stream: seed in the low 32 bits, this tag in the high ones, so that it is never the
 * main stream's (seeded by the 32-bit seed alone) and draws from neither change the other. */
#define GUST_STREAM 0x6775737400000000ULL /* "gust" */
#define RHO_AIR 1.25 /* kg/m3, EN 1991-1-4, 4.5, recommended value (system.plant.RHO_AIR) */
/* (v / v_stribeck)^2 beyond which the Stribeck factor 1 + e exp(-z^2), e <= 2, is 1 to the last
 * bit: 2 exp(-40) = 8.5e-18, under half an ulp of 1 (1.1e-16). */
#define STRIBECK_CUT_SQUARED 40.0
/* The small force laws that every evaluation of the derivatives calls, inlined into it: as calls
 * they cost the plant step about a third more (bench/bench_plant.py). */
#if defined(__GNUC__)
#define FORCE_LAW static inline __attribute__((always_inline))
#else
#define FORCE_LAW static inline
#endif

double model_time(const ModelData *m) {
    return (double)m->n_substeps * (m->Ts / SUBSTEPS_PER_SAMPLE);
}

/* ------------------------------------------------------------------------- parameter checks */

#define REQUIRE(cond, name, rule)                                                               \
    do {                                                                                        \
        if (!(cond)) {                                                                          \
            fmu_log(inst, fmi2Error, "invalid parameter %s = %g: %s", #name, (double)(m->name), \
                    rule);                                                                      \
            return fmi2Error;                                                                   \
        }                                                                                       \
    } while (0)

#define POSITIVE(name) REQUIRE(isfinite(m->name) && m->name > 0, name, "must be > 0")
#define NON_NEGATIVE(name) REQUIRE(isfinite(m->name) && m->name >= 0, name, "must be >= 0")

static int obstacle_has_law(int kind);

static fmi2Status check_parameters(FmuInstance *inst, const ModelData *m) {
    POSITIVE(m_leaf);
    POSITIVE(J_motor);
    POSITIVE(r_pinion);
    POSITIVE(gear_ratio);
    REQUIRE(isfinite(m->efficiency) && m->efficiency > 0 && m->efficiency <= 1, efficiency,
            "must be in (0, 1]");
    POSITIVE(K_t);
    POSITIVE(k_drive);
    NON_NEGATIVE(d_drive);
    NON_NEGATIVE(mu_roll);
    NON_NEGATIVE(b_leaf);
    NON_NEGATIVE(b_motor);
    POSITIVE(v_coulomb);
    REQUIRE(isfinite(m->ripple_amplitude) && fabs(m->ripple_amplitude) < 1, ripple_amplitude,
            "must be in (-1, 1)");
    POSITIVE(ripple_wavelength);
    REQUIRE(isfinite(m->mass_variation) && m->mass_variation >= 0 && m->mass_variation < 0.5,
            mass_variation, "must be in [0, 0.5)");
    REQUIRE(isfinite(m->friction_variation) && m->friction_variation >= 0 &&
                m->friction_variation < 0.5,
            friction_variation, "must be in [0, 0.5)");
    POSITIVE(stroke);
    POSITIVE(v_max);
    POSITIVE(t_ramp);
    POSITIVE(a_decel);
    REQUIRE(isfinite(m->v_creep) && m->v_creep > 0 && m->v_creep <= m->v_max, v_creep,
            "must be in (0, v_max]");
    REQUIRE(isfinite(m->creep_distance) && m->creep_distance >= 0 && m->creep_distance < m->stroke,
            creep_distance, "must be in [0, stroke)");
    REQUIRE(isfinite(m->Ts) && m->Ts >= 1e-5 && m->Ts <= 0.1, Ts, "must be in [1e-5, 0.1] s");
    NON_NEGATIVE(Kp);
    NON_NEGATIVE(Ki);
    POSITIVE(i_max);
    NON_NEGATIVE(speed_slew_limit);
    REQUIRE(isfinite(m->T_current) && m->T_current >= m->Ts / SUBSTEPS_PER_SAMPLE, T_current,
            "must be >= Ts/10, the integration step");
    NON_NEGATIVE(sigma_current);
    REQUIRE(m->resolver_bits >= 0 && m->resolver_bits <= 24, resolver_bits, "must be in [0, 24]");
    NON_NEGATIVE(sigma_speed);
    NON_NEGATIVE(sigma_accel);
    NON_NEGATIVE(vibration_rms);
    REQUIRE(isfinite(m->vibration_frequency) && m->vibration_frequency > 0 &&
                m->vibration_frequency < 0.5 / m->Ts,
            vibration_frequency, "must be in (0, 1/(2 Ts))");
    REQUIRE(isfinite(m->vibration_damping) && m->vibration_damping > 0 &&
                m->vibration_damping < 1,
            vibration_damping, "must be in (0, 1)");
    REQUIRE(m->obstacle >= 0 && m->obstacle < OBSTACLE_KINDS, obstacle,
            "must be " OBSTACLE_CHOICES);
    REQUIRE(obstacle_has_law(m->obstacle), obstacle,
            "is a kind of system/plant.py OBSTACLES without a force law in model.c (contact_force)");
    if (m->obstacle != OBSTACLE_NONE)
        REQUIRE(isfinite(m->x_obstacle) && m->x_obstacle > 0 && m->x_obstacle <= m->stroke,
                x_obstacle, "must lie within the stroke, (0, stroke]");
    POSITIVE(k_stiff);
    NON_NEGATIVE(d_stiff);
    POSITIVE(k_bumper);
    POSITIVE(bumper_travel);
    NON_NEGATIVE(d_bumper);
    POSITIVE(stop_decel);
    NON_NEGATIVE(reverse_delay);
    POSITIVE(reverse_speed);
    NON_NEGATIVE(reverse_distance);
    REQUIRE(m->fault_kind >= 0 && m->fault_kind < FAULT_KINDS, fault_kind,
            "must be " FAULT_CHOICES);
    REQUIRE(isfinite(m->fault_time) && m->fault_time >= 0 && m->fault_time <= MAX_FAULT_TIME,
            fault_time, "must be in [0, 1e6] s");
    REQUIRE(isfinite(m->fault_duration) && m->fault_duration >= 0 &&
                m->fault_duration <= MAX_FAULT_TIME,
            fault_duration, "must be in [0, 1e6] s");
    REQUIRE(isfinite(m->fault_period) && (m->fault_period == 0 ||
                (m->fault_period >= m->Ts && m->fault_period <= MAX_FAULT_TIME)),
            fault_period, "must be 0 (one event) or in [Ts, 1e6] s");
    POSITIVE(accel_range);
    REQUIRE(isfinite(m->current_spike), current_spike, "must be finite");
    REQUIRE(isfinite(m->resolver_glitch), resolver_glitch, "must be finite");
    NON_NEGATIVE(torque_report_lag);
    NON_NEGATIVE(accel_lag);
    REQUIRE(isfinite(m->torque_report_delay) && m->torque_report_delay >= 0 &&
                m->torque_report_delay / m->Ts <= REPORT_DELAY_MAX_SAMPLES,
            torque_report_delay, "must be in [0, 2048 Ts]");
    REQUIRE(isfinite(m->speed_report_delay) && m->speed_report_delay >= 0 &&
                m->speed_report_delay / m->Ts <= REPORT_DELAY_MAX_SAMPLES,
            speed_report_delay, "must be in [0, 2048 Ts]");
    {
        const double n = m->sensor_period / m->Ts;
        REQUIRE(isfinite(m->sensor_period) && (m->sensor_period == 0 ||
                    (n >= 1 - 1e-9 && n <= 1e6 && fabs(n - round(n)) < 1e-6)),
                sensor_period, "must be 0 (every Ts) or a whole multiple of Ts");
    }
    REQUIRE(isfinite(m->F_external), F_external, "must be finite");
    NON_NEGATIVE(gust_rms);
    REQUIRE(isfinite(m->gust_bandwidth) && m->gust_bandwidth > 0 &&
                m->gust_bandwidth <= 0.5 / m->Ts,
            gust_bandwidth, "must be in (0, 1/(2 Ts)]");
    REQUIRE(isfinite(m->gust_admittance) && m->gust_admittance >= 0 &&
                m->gust_admittance <= 0.5 / m->Ts,
            gust_admittance, "must be 0 (none) or in (0, 1/(2 Ts)]");
    NON_NEGATIVE(drag_force);
    NON_NEGATIVE(drag_start);
    REQUIRE(isfinite(m->drag_end) && m->drag_end >= m->drag_start, drag_end,
            "must be >= drag_start");
    REQUIRE(isfinite(m->breakaway_ratio) && (m->breakaway_ratio == 0 ||
                (m->breakaway_ratio >= 1 && m->breakaway_ratio <= 3)),
            breakaway_ratio, "must be 0 (no stick state) or in [1, 3]");
    POSITIVE(v_stribeck);
    NON_NEGATIVE(k_endstop);
    NON_NEGATIVE(d_endstop);
    NON_NEGATIVE(V_supply);
    POSITIVE(R_winding);
    NON_NEGATIVE(brake_torque);
    POSITIVE(brake_speed);
    REQUIRE(isfinite(m->wind_speed) && fabs(m->wind_speed) <= 70, wind_speed,
            "must be in [-70, 70] m/s");
    POSITIVE(leaf_area);
    NON_NEGATIVE(cd_normal);
    NON_NEGATIVE(cd_along);
    return fmi2OK;
}

/* ------------------------------------------------------------------------------- physics */

/* Load-cell force of the obstacle on the leaf at position x [m], speed v [m/s]; >= 0. One case
 * per kind of the generated enum (system/plant.py OBSTACLES); a kind without a case has no force
 * law: obstacle_has_law refuses it at initialisation, so it never reaches the default here. */
FORCE_LAW double contact_force(const ModelData *m, double x, double v) {
    const double d = x - m->x_obstacle;
    if (d <= 0) return 0.0;
    double f;
    switch (m->obstacle) {
    case OBSTACLE_STIFF:
        f = m->k_stiff * d + m->d_stiff * v;
        break;
    case OBSTACLE_SOFT:
        if (d <= m->bumper_travel) { /* the bumper compresses */
            f = m->k_bumper * d + m->d_bumper * v;
        } else { /* the bumper has bottomed out: the load cell behind it takes over */
            f = m->k_bumper * m->bumper_travel + m->k_stiff * (d - m->bumper_travel) +
                m->d_stiff * v;
        }
        break;
    case OBSTACLE_NONE:
    default:
        return 0.0;
    }
    return f > 0 ? f : 0.0; /* a contact pushes, it never pulls */
}

/* Whether contact_force has a law for obstacle kind `kind` (its cases, in the same order). */
static int obstacle_has_law(int kind) {
    switch (kind) {
    case OBSTACLE_NONE:
    case OBSTACLE_STIFF:
    case OBSTACLE_SOFT:
        return 1;
    default:
        return 0;
    }
}

/* The drag zone's force against the motion at position x [m], speed v [m/s]: drag_force within
 * [drag_start, drag_end), smoothed near zero speed like the Coulomb friction. */
static double drag_zone_force(const ModelData *m, double x, double v) {
    if (m->drag_force == 0 || x < m->drag_start || x >= m->drag_end) return 0.0;
    return m->drag_force * tanh(v / m->v_coulomb);
}

/* The world's force on the leaf, + closing: the external force and the wind's along-travel load
 * (F_steady) with the gust, less the drag. Exactly +0.0 on defaults, so that subtracting it
 * leaves the resisting force bit for bit. */
static double world_force(const ModelData *m, double x, double v) {
    return (m->F_steady + m->gust) - drag_zone_force(m, x, v);
}

/* The end stops' force on the leaf at x [m], speed v [m/s], + closing: a spring-damper at x = 0
 * and at x = stroke that pushes the leaf back into the travel and never pulls; 0 within it. */
FORCE_LAW double end_stop_force(const ModelData *m, double x, double v) {
    if (m->k_endstop == 0) return 0.0;
    if (x < 0) {
        const double f = -m->k_endstop * x - m->d_endstop * v;
        return f > 0 ? f : 0.0;
    }
    if (x > m->stroke) {
        const double f = -m->k_endstop * (x - m->stroke) - m->d_endstop * v;
        return f < 0 ? f : 0.0;
    }
    return 0.0;
}

/* tanh(v / v_coulomb), the rolling friction's smoothing near zero speed, bit for bit, without
 * the division and the call where it is +-1 to the last bit: for |x| >= 22, 1 - tanh(x) is below
 * 2e-19, under half an ulp of 1, and libm's tanh (fdlibm's, as glibc's and musl's) returns +-1
 * there too; a leaf faster than v_saturated (22.5 v_coulomb, rounded: the quotient is then at
 * least 22) is there, which takes the division off the integration's critical path for most of
 * a closing. */
static double friction_smoothing(const ModelData *m, double v) {
    if (v > m->v_saturated) return 1.0;
    if (v < -m->v_saturated) return -1.0;
    const double x = v / m->v_coulomb;
    if (x >= 22.0) return 1.0;
    if (x <= -22.0) return -1.0;
    return tanh(x);
}

/* The rail ripple's phase 2 pi x / ripple_wavelength [rad]; a division by a power of two is the
 * multiplication by its reciprocal, both exact roundings of the same number (0.5 m on defaults). */
static double ripple_phase(const ModelData *m, double x) {
    const double t = TWO_PI * x;
    return m->ripple_inverse != 0 ? t * m->ripple_inverse : t / m->ripple_wavelength;
}

/* The magnitude of the leaf's Coulomb friction at x [m], speed v [m/s]: the rolling friction
 * with the rail ripple, plus the wind's normal load on the guides, times the Stribeck factor
 * 1 + (breakaway_ratio - 1) exp(-(v/v_stribeck)^2) while the stick state is on: at rest it is
 * the breakaway force. On defaults of the world the product of the equations, bit for bit. */
FORCE_LAW double coulomb_level(const ModelData *m, double x, double v) {
    double F = m->F_roll_gain * (1.0 + m->ripple_amplitude * sin(ripple_phase(m, x)));
    if (m->F_guide != 0) F += m->F_guide;
    if (m->stribeck_excess > 0 && fabs(v) < m->v_stribeck_cut) {
        const double z = v / m->v_stribeck;
        F *= 1.0 + m->stribeck_excess * exp(-z * z);
    }
    return F;
}

/* What resists the leaf's motion at x [m], v [m/s] [N, + against closing]: friction, viscous
 * loss, the obstacle, less the world's force and the end stops'. */
FORCE_LAW double leaf_resistance(const ModelData *m, double x_l, double v_l) {
    const double F_roll = coulomb_level(m, x_l, v_l) * friction_smoothing(m, v_l);
    double F = F_roll + m->b_leaf_f * v_l + contact_force(m, x_l, v_l) - world_force(m, x_l, v_l);
    if (m->k_endstop > 0) F -= end_stop_force(m, x_l, v_l);
    return F;
}

/* The drivetrain's shaft force F_s at the state s [N] (two-mass drivetrain). */
FORCE_LAW double shaft_force(const ModelData *m, const double *s) {
    return m->k_drive * (s[S_X_MOTOR] - s[S_X_LEAF]) + m->d_drive * (s[S_V_MOTOR] - s[S_V_LEAF]);
}

/* di/dt of the inner current loop at the state s: towards the held command, within what the
 * supply can drive against the back-EMF, (+-V_supply - K_t omega_m) / R_winding. */
FORCE_LAW double current_rate(const ModelData *m, const double *s) {
    double target = m->i_applied;
    if (m->V_supply > 0) {
        const double emf = m->emf_current * s[S_V_MOTOR];
        const double hi = m->i_supply - emf, lo = -m->i_supply - emf;
        target = target > hi ? hi : (target < lo ? lo : target);
    }
    return (target - s[S_CURRENT]) / m->T_current;
}

/* Time derivative ds of the continuous state s; returns the leaf acceleration via a_leaf.
 * The products of parameters are model_initialize's (F_roll_gain ...), the same terms. A stuck
 * leaf (a held motor) has speed 0 and no acceleration; an engaged brake that slips resists the
 * motor's motion with F_hold, smoothed near zero speed like the Coulomb friction. */
static void derivatives(const ModelData *m, const double *s, double *ds, double *a_leaf) {
    const double F_motor = m->F_motor_gain * s[S_CURRENT] / m->tau;
    const double x_l = s[S_X_LEAF], v_l = s[S_V_LEAF];

    ds[S_CURRENT] = current_rate(m, s);
    if (m->rigid_drivetrain) {
        double a = 0.0;
        if (!m->stuck) {
            double F_leaf = leaf_resistance(m, x_l, v_l);
            if (m->braked) F_leaf += m->F_hold * friction_smoothing(m, v_l);
            a = (F_motor - m->b_motor_f * v_l - F_leaf) / m->m_rigid;
        }
        ds[S_X_MOTOR] = ds[S_X_LEAF] = v_l;
        ds[S_V_MOTOR] = ds[S_V_LEAF] = a;
    } else {
        const double v_m = s[S_V_MOTOR];
        const double F_shaft = m->k_drive * (s[S_X_MOTOR] - x_l) + m->d_drive * (v_m - v_l);
        ds[S_X_MOTOR] = v_m;
        if (m->motor_held) {
            ds[S_V_MOTOR] = 0.0;
        } else if (m->braked) {
            ds[S_V_MOTOR] = (F_motor - m->b_motor_f * v_m - F_shaft -
                             m->F_hold * friction_smoothing(m, v_m)) / m->m_motor;
        } else {
            ds[S_V_MOTOR] = (F_motor - m->b_motor_f * v_m - F_shaft) / m->m_motor;
        }
        ds[S_X_LEAF] = v_l;
        ds[S_V_LEAF] = m->stuck ? 0.0 : (F_shaft - leaf_resistance(m, x_l, v_l)) / m->m_leaf_actual;
    }
    *a_leaf = ds[S_V_LEAF];
}

/* The net force on the leaf but its Coulomb friction and the brake, + closing [N], at the state
 * s; with the rigid drivetrain, on the whole drivetrain (the motor's force included). */
static double leaf_net_force(const ModelData *m, const double *s) {
    const double x_l = s[S_X_LEAF], v_l = s[S_V_LEAF];
    double F = world_force(m, x_l, v_l) + end_stop_force(m, x_l, v_l) - m->b_leaf_f * v_l -
               contact_force(m, x_l, v_l);
    if (m->rigid_drivetrain)
        return F + m->F_motor_gain * s[S_CURRENT] / m->tau - m->b_motor_f * v_l;
    return F + shaft_force(m, s);
}

/* The net force on the motor but the brake, + closing [N] (two-mass drivetrain). */
static double motor_net_force(const ModelData *m, const double *s) {
    return m->F_motor_gain * s[S_CURRENT] / m->tau - m->b_motor_f * s[S_V_MOTOR] -
           shaft_force(m, s);
}

/* The stick/slip state machine, evaluated after each integration step (v_leaf, v_motor: the
 * speeds before it). A stuck body breaks away when the net force on it, evaluated at rest,
 * exceeds what holds it (`hold`: the breakaway force, the brake's); a slipping body slower than
 * v_coulomb, or whose speed changed sign in the step, sticks when the net force is within
 * `hold`. A body that sticks has its speed set to exactly 0 (a loss of at most m v_coulomb^2 / 2
 * of kinetic energy); while stuck, derivatives() holds it. */
static void stick_or_slip(ModelData *m, double v_leaf, double v_motor) {
    double *s = m->s;
    if (m->braked && !m->rigid_drivetrain) { /* the brake on the motor shaft */
        const double v = s[S_V_MOTOR];
        if (m->motor_held || fabs(v) < m->v_coulomb || v * v_motor <= 0) {
            double rest[N_STATES];
            for (int j = 0; j < N_STATES; j++) rest[j] = s[j];
            rest[S_V_MOTOR] = 0.0;
            m->motor_held = fabs(motor_net_force(m, rest)) <= m->F_hold;
            if (m->motor_held) s[S_V_MOTOR] = 0.0;
        }
    }
    if (m->breakaway_ratio > 0 || (m->braked && m->rigid_drivetrain)) { /* the leaf */
        const double v = s[S_V_LEAF];
        if (m->stuck || fabs(v) < m->v_coulomb || v * v_leaf <= 0) {
            double rest[N_STATES];
            for (int j = 0; j < N_STATES; j++) rest[j] = s[j];
            rest[S_V_LEAF] = 0.0;
            if (m->rigid_drivetrain) rest[S_V_MOTOR] = 0.0;
            double hold = m->breakaway_ratio > 0 ? coulomb_level(m, rest[S_X_LEAF], 0.0) : 0.0;
            if (m->braked && m->rigid_drivetrain) hold += m->F_hold;
            m->stuck = fabs(leaf_net_force(m, rest)) <= hold;
            if (m->stuck) {
                s[S_V_LEAF] = 0.0;
                if (m->rigid_drivetrain) s[S_V_MOTOR] = 0.0;
            }
        }
    }
}

static void rk4_step(ModelData *m, double h) {
    double k1[N_STATES], k2[N_STATES], k3[N_STATES], k4[N_STATES], tmp[N_STATES], a;
    if (m->ds_substep == m->n_substeps) { /* update_true_outputs had them on this state */
        for (int j = 0; j < N_STATES; j++) k1[j] = m->ds[j];
        k1[S_CURRENT] = current_rate(m, m->s); /* a new command */
    } else {
        derivatives(m, m->s, k1, &a);
    }
    for (int j = 0; j < N_STATES; j++) tmp[j] = m->s[j] + 0.5 * h * k1[j];
    derivatives(m, tmp, k2, &a);
    for (int j = 0; j < N_STATES; j++) tmp[j] = m->s[j] + 0.5 * h * k2[j];
    derivatives(m, tmp, k3, &a);
    for (int j = 0; j < N_STATES; j++) tmp[j] = m->s[j] + h * k3[j];
    derivatives(m, tmp, k4, &a);
    for (int j = 0; j < N_STATES; j++)
        m->s[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
}

/* Continuous outputs at the current state. */
static void update_true_outputs(ModelData *m) {
    derivatives(m, m->s, m->ds, &m->a_true);
    m->ds_substep = m->n_substeps;
    m->x_leaf = m->s[S_X_LEAF];
    m->v_true = m->s[S_V_LEAF];
    m->omega_true = m->s[S_V_MOTOR] / m->tau;
    m->F_contact = contact_force(m, m->s[S_X_LEAF], m->s[S_V_LEAF]);
    m->F_wind = m->F_steady + m->gust;
    m->F_drag = drag_zone_force(m, m->s[S_X_LEAF], m->s[S_V_LEAF]);
    m->F_endstop = end_stop_force(m, m->s[S_X_LEAF], m->s[S_V_LEAF]);
    m->F_friction = m->stuck ? leaf_net_force(m, m->s)
                             : coulomb_level(m, m->s[S_X_LEAF], m->s[S_V_LEAF]) *
                                   friction_smoothing(m, m->s[S_V_LEAF]);
}

/* The next integration step's gust: the free-stream gust is a first-order Gauss-Markov
 * (Ornstein-Uhlenbeck) process of corner frequency gust_bandwidth, discretised exactly at the
 * step Ts/10; the leaf averages it over its area (the aerodynamic admittance), a first-order
 * low-pass at gust_admittance, so that the force on the leaf has rms gust_rms. Held over the step. */
static void advance_gust(ModelData *m) {
    if (m->gust_rms > 0) {
        m->gust_free = m->gust_a * m->gust_free + m->gust_b * rng_normal(&m->gust_rng);
        m->gust = m->gust_c < 1.0 ? m->gust + m->gust_c * (m->gust_free - m->gust) : m->gust_free;
    }
}

/* ------------------------------------------------------------------- sensors and controller */

static double noise(ModelData *m, double sigma) {
    return (m->noise_enabled && sigma > 0) ? sigma * rng_normal(&m->rng) : 0.0;
}

static double quantised_angle(const ModelData *m, double theta) {
    if (m->resolver_bits == 0) return theta;
    const double q = TWO_PI / (double)(1L << m->resolver_bits);
    return floor(theta / q) * q;
}

/* The injected sensor fault at sample k: whether k lies in the fault window [fault_time,
 * fault_time + fault_duration), and whether a one-sample event (spike, lost sample) falls on k. */
static int fault_window(const ModelData *m, int64_t k) {
    return m->fault_kind != FAULT_NONE && k >= m->fault_k_start && k < m->fault_k_end;
}

static int fault_event(const ModelData *m, int64_t k) {
    if (!fault_window(m, k)) return 0;
    if (m->fault_k_period > 0) return (k - m->fault_k_start) % m->fault_k_period == 0;
    return k == m->fault_k_start;
}

/* Applies the injected sensor fault to the readings of sample k; `held` are the readings of the
 * previous sample (i, omega, a, x). Draws no random number. */
static void apply_sensor_fault(ModelData *m, int64_t k, const double held[4]) {
    if (!fault_window(m, k)) return;
    switch (m->fault_kind) {
    case FAULT_ACCEL_DROPOUT:
        m->a_meas = 0.0;
        break;
    case FAULT_ACCEL_STUCK:
        if (k == m->fault_k_start) m->fault_stuck_value = m->a_meas;
        m->a_meas = m->fault_stuck_value;
        break;
    case FAULT_ACCEL_SATURATION:
        m->a_meas = fmax(-m->accel_range, fmin(m->accel_range, m->a_meas));
        break;
    case FAULT_CURRENT_SPIKES:
        if (fault_event(m, k)) m->i_meas += m->current_spike;
        break;
    case FAULT_LOST_SAMPLE:
        if (fault_event(m, k)) {
            m->i_meas = held[0];
            m->omega_meas = held[1];
            m->a_meas = held[2];
            m->x_meas = held[3];
        }
        break;
    default: /* FAULT_RESOLVER_GLITCH acts on the angle, in sample_sensors */
        break;
    }
}

/* The reading x of sample k delayed by n samples through `ring` (n <= REPORT_DELAY_MAX_SAMPLES);
 * until n samples have passed, the reading the sensor started with. */
static double delayed(double *ring, int64_t n, int64_t k, double x) {
    if (n == 0) return x;
    if (k == 0)
        for (int64_t j = 0; j < n; j++) ring[j] = x;
    double *slot = &ring[k % n];
    const double out = *slot;
    *slot = x;
    return out;
}

/* The current as the drive reports it at sample k: the measured current filtered by
 * torque_report_lag, then delayed by torque_report_delay (both off on defaults, where the
 * reading passes untouched). */
static double reported_current(ModelData *m, int64_t k, double i) {
    if (m->report_filter_gain > 0) {
        if (k == 0) m->report_filtered = i; /* the filter starts settled on the first reading */
        m->report_filtered += m->report_filter_gain * (i - m->report_filtered);
        i = m->report_filtered;
    }
    return delayed(m->report_ring, m->report_delay_samples, k, i);
}

/* Sample and hold of what the sensors report: between two reported samples (sensor_period) the
 * outputs keep the last one. Called after the controller has used the fresh readings. */
static void hold_reported(ModelData *m, int64_t k) {
    double *out[4] = {&m->i_meas, &m->omega_meas, &m->a_meas, &m->x_meas};
    const int report = m->report_hold_samples <= 1 || k % m->report_hold_samples == 0;
    for (int j = 0; j < 4; j++) {
        if (report) m->reported[j] = *out[j];
        else *out[j] = m->reported[j];
    }
}

/* Samples the sensors at the current instant (called at every multiple of Ts). */
static void sample_sensors(ModelData *m) {
    update_true_outputs(m);
    const int64_t k = m->n_substeps / SUBSTEPS_PER_SAMPLE;
    const double held[4] = {m->i_meas, m->omega_meas, m->a_meas, m->x_meas};
    double theta_q = quantised_angle(m, m->s[S_X_MOTOR] / m->tau);
    if (m->fault_kind == FAULT_RESOLVER_GLITCH && k >= m->fault_k_start)
        theta_q += m->resolver_glitch; /* the jump stays: one speed spike, a position offset */
    m->omega_meas = (theta_q - m->theta_q_prev) / m->Ts + noise(m, m->sigma_speed);
    m->theta_q_prev = theta_q;
    m->x_meas = theta_q * m->tau;
    m->i_meas = reported_current(m, k, m->s[S_CURRENT] + noise(m, m->sigma_current));

    /* Rolling vibration: a resonance driven by white noise, its amplitude growing with speed. */
    double vibration = 0.0;
    if (m->noise_enabled && m->vibration_rms > 0) {
        const double y = m->vib_a1 * m->vib[0] + m->vib_a2 * m->vib[1] +
                         m->vib_gain * rng_normal(&m->rng);
        m->vib[1] = m->vib[0];
        m->vib[0] = y;
        vibration = m->vibration_rms * fabs(m->v_true) / m->v_max * y;
    }
    m->a_meas = m->a_true + vibration + noise(m, m->sigma_accel);
    if (m->accel_filter_gain > 0) { /* the accelerometer's anti-aliasing filter */
        if (k == 0) m->accel_filtered = m->a_meas;
        m->accel_filtered += m->accel_filter_gain * (m->a_meas - m->accel_filtered);
        m->a_meas = m->accel_filtered;
    }
    apply_sensor_fault(m, k, held);
}

/* Speed reference of the closing profile and of the stop reaction, from measured position. */
static double speed_reference(ModelData *m, double t) {
    if (m->stop && !m->stopped) {
        m->stopped = 1;
        m->t_stop = t;
        m->v_stop0 = m->v_ref;
    }
    if (m->stopped) {
        if (!m->reversing && m->reverse_enabled && t - m->t_stop >= m->reverse_delay) {
            m->reversing = 1;
            m->x_reverse0 = m->x_meas;
        }
        if (!m->reversing) return fmax(0.0, m->v_stop0 - m->stop_decel * (t - m->t_stop));
        /* The reversal ends after reverse_distance, or at the open position (x = 0) if that
         * comes first, braking at stop_decel so that the leaf stops there. */
        const double to_go = m->x_meas - fmax(m->x_reverse0 - m->reverse_distance, 0.0);
        if (to_go > 0) {
            const double v_brake = fmax(sqrt(2.0 * m->stop_decel * to_go), m->v_creep);
            return fmax(-fmin(m->reverse_speed, v_brake), m->v_ref - m->stop_decel * m->Ts);
        }
        /* Reversal done: hold still, then switch the drive off once the leaf is at rest. */
        if (fabs(m->omega_meas * m->tau) < 0.5 * m->v_creep) m->drive_on = 0;
        return 0.0;
    }
    const double remaining = m->stroke - m->x_meas;
    if (m->closed || remaining <= 0) {
        m->closed = 1;
        m->drive_on = 0; /* limit switch: the drive is switched off in the closed position */
        return 0.0;
    }
    const double v_up = m->v_max * t / m->t_ramp;
    /* The ramp-down aims at creep_distance before closed; from there the leaf creeps (remaining
     * - 0.0 is remaining, to the bit, on defaults). */
    const double v_down =
        fmax(sqrt(2.0 * m->a_decel * fmax(remaining - m->creep_distance, 0.0)), m->v_creep);
    return fmin(m->v_max, fmin(v_up, v_down));
}

/* PI speed controller on the measured motor speed, with clamping anti-windup:
 *   I(k) = I(k-1) + Ki Ts e(k),   i_cmd(k) = sat(Kp e(k) + I(k)),
 * and I is held at the value that puts the output on the limit while saturated. */
static void control_step(ModelData *m, double t) {
    m->v_ref = speed_reference(m, t);
    double command = 0.0;
    /* Speed feedback with the drive's plausibility check: a one-sample resolver glitch beyond
     * what the motor can physically do is ignored for that sample; a real step, confirmed by
     * the next sample, passes one sample late. A sample within the limit of the sample before
     * the previous one is a return after a small glitch that passed, never held. */
    const double jump = m->speed_slew_limit * m->Ts;
    double omega = m->omega_meas;
    if (jump > 0 && fabs(omega - m->omega_control) > jump && fabs(omega - m->omega_previous) > jump
        && fabs(omega - m->omega_previous2) > jump)
        omega = m->omega_control;
    m->omega_previous2 = m->omega_previous;
    m->omega_previous = m->omega_meas;
    m->omega_control = omega;
    if (m->drive_on) {
        const double e = m->v_ref / m->tau - omega;
        double integrator = m->integrator + m->Ki * m->Ts * e;
        command = m->Kp * e + integrator;
        /* The current limit, and what the supply can drive against the back-EMF at the speed
         * the drive measures, so that the integrator does not wind up on the voltage limit. */
        double hi = m->i_max, lo = -m->i_max;
        if (m->V_supply > 0) {
            const double emf = m->emf_current * m->tau * omega;
            hi = fmin(hi, m->i_supply - emf);
            lo = fmax(lo, -m->i_supply - emf);
            if (lo > hi) lo = hi = fmin(m->i_max, fmax(-m->i_max, -emf));
        }
        if (command > hi || command < lo) {
            command = command > hi ? hi : lo;
            integrator = fmax(lo, fmin(hi, command - m->Kp * e));
        }
        m->integrator = integrator;
    } else {
        m->integrator = 0.0;
        /* the drive is off and the leaf at rest, by the drive's own speed: the holding brake
         * engages (it is not rated to stop a moving leaf) */
        if (m->F_hold > 0 && !m->braked && fabs(omega * m->tau) < m->brake_speed) {
            m->braked = 1;
            m->ds_substep = -1; /* the derivatives cached at this state did not have it */
        }
    }
    /* One sample of computation delay: the command computed now acts from the next sample. */
    m->i_applied = m->i_cmd;
    m->i_cmd = command;
    m->T_cmd = m->K_t * command;
}

static void sample(ModelData *m) {
    sample_sensors(m);
    control_step(m, model_time(m));
    /* What is reported, after the drive's speed loop has used its own fresh reading. */
    const int64_t k = m->n_substeps / SUBSTEPS_PER_SAMPLE;
    if (m->speed_delay_samples > 0)
        m->omega_meas = delayed(m->speed_ring, m->speed_delay_samples, k, m->omega_meas);
    if (m->report_hold_samples > 1) hold_reported(m, k);
}

/* ----------------------------------------------------------------------- FMI callbacks */

fmi2Status model_initialize(FmuInstance *inst, ModelData *m) {
    if (check_parameters(inst, m) != fmi2OK) return fmi2Error;
    m->tau = m->r_pinion / m->gear_ratio;
    m->m_motor = m->J_motor / (m->tau * m->tau);

    /* Per-closing variation first, so that it does not depend on noise_enabled. */
    rng_seed(&m->rng, (uint64_t)(uint32_t)m->seed);
    const double mass_draw = rng_normal(&m->rng), friction_draw = rng_normal(&m->rng);
    m->m_leaf_actual = m->m_leaf * fmax(0.5, 1.0 + m->mass_variation * mass_draw);
    m->friction_factor = fmax(0.2, 1.0 + m->friction_variation * friction_draw);
    const double f = m->friction_factor;
    m->F_roll_gain = m->mu_roll * m->m_leaf_actual * GRAVITY * f;
    m->F_motor_gain = m->efficiency * m->K_t;
    m->b_leaf_f = m->b_leaf * f;
    m->b_motor_f = m->b_motor * f;
    m->m_rigid = m->m_motor + m->m_leaf_actual;
    m->v_saturated = 22.5 * m->v_coulomb;
    /* The drive's limits: the Stribeck factor, the wind, the supply, the brake. */
    m->stribeck_excess = m->breakaway_ratio > 0 ? m->breakaway_ratio - 1.0 : 0.0;
    m->v_stribeck_cut = m->v_stribeck * sqrt(STRIBECK_CUT_SQUARED);
    const double q = 0.5 * RHO_AIR * m->wind_speed * fabs(m->wind_speed) * m->leaf_area;
    m->F_steady = m->wind_speed != 0 ? m->F_external + m->cd_along * q : m->F_external;
    m->F_guide = m->wind_speed != 0 ? m->mu_roll * f * m->cd_normal * fabs(q) : 0.0;
    m->i_supply = m->V_supply / m->R_winding;
    m->emf_current = m->K_t / (m->R_winding * m->tau);
    m->F_hold = m->brake_torque / m->tau;
    int exponent;
    m->ripple_inverse = frexp(m->ripple_wavelength, &exponent) == 0.5
                            ? ldexp(1.0, 1 - exponent) : 0.0; /* 0: not a power of two */

    const double w0 = TWO_PI * m->vibration_frequency, z = m->vibration_damping;
    const double r = exp(-z * w0 * m->Ts);
    m->vib_a1 = 2.0 * r * cos(w0 * sqrt(1.0 - z * z) * m->Ts);
    m->vib_a2 = -r * r;
    const double a1 = m->vib_a1, a2 = m->vib_a2;
    const double variance = (1.0 - a2) / ((1.0 + a2) * ((1.0 - a2) * (1.0 - a2) - a1 * a1));
    m->vib_gain = 1.0 / sqrt(variance); /* unit-variance resonator output */
    m->vib[0] = m->vib[1] = 0.0;

    /* Gusts from their own stream, started in their (continuous-time) stationary distribution.
     * With the admittance (corner b = 2 pi gust_admittance) on the free stream (corner a), the leaf's gust
     * y has variance s^2 b/(a + b) for a free stream of variance s^2, and Cov(free, y) = Var(y):
     * s is chosen so that y has rms gust_rms, and y is drawn first, then free = y + the rest. */
    rng_seed(&m->gust_rng, GUST_STREAM | (uint64_t)(uint32_t)m->seed);
    const double a = TWO_PI * m->gust_bandwidth, b = TWO_PI * m->gust_admittance;
    const double share = b > 0 ? b / (a + b) : 1.0; /* Var(y) / Var(free) */
    const double s_free = m->gust_rms / sqrt(share);
    m->gust_a = exp(-a * m->Ts / SUBSTEPS_PER_SAMPLE);
    m->gust_b = s_free * sqrt(-expm1(-2.0 * a * m->Ts / SUBSTEPS_PER_SAMPLE));
    m->gust_c = b > 0 ? -expm1(-b * m->Ts / SUBSTEPS_PER_SAMPLE) : 1.0;
    m->gust = m->gust_free = 0.0;
    if (m->gust_rms > 0) {
        m->gust = m->gust_rms * rng_normal(&m->gust_rng);
        m->gust_free = b > 0 ? m->gust + s_free * sqrt(1.0 - share) * rng_normal(&m->gust_rng)
                             : m->gust;
    }

    /* Fault window in sample indices (the sensors are sampled at k Ts). */
    m->fault_k_start = (int64_t)ceil(m->fault_time / m->Ts - 1e-9);
    m->fault_k_end = m->fault_k_start + (int64_t)llround(m->fault_duration / m->Ts);
    m->fault_k_period = (int64_t)llround(m->fault_period / m->Ts);
    m->fault_stuck_value = 0.0;

    m->report_filter_gain = m->torque_report_lag > 0 ? -expm1(-m->Ts / m->torque_report_lag) : 0.0;
    m->report_filtered = 0.0;
    m->accel_filter_gain = m->accel_lag > 0 ? -expm1(-m->Ts / m->accel_lag) : 0.0;
    m->accel_filtered = 0.0;
    m->report_delay_samples = (int64_t)llround(m->torque_report_delay / m->Ts);
    m->speed_delay_samples = (int64_t)llround(m->speed_report_delay / m->Ts);
    m->report_hold_samples = m->sensor_period > 0 ? (int64_t)llround(m->sensor_period / m->Ts) : 1;

    for (int j = 0; j < N_STATES; j++) m->s[j] = 0.0;
    m->n_substeps = 0;
    m->ds_substep = -1; /* none yet: sample() below takes them */
    m->integrator = m->i_applied = m->i_cmd = 0.0;
    m->omega_control = m->omega_previous = m->omega_previous2 = 0.0;
    m->drive_on = 1;
    m->closed = m->stopped = m->reversing = 0;
    m->stuck = m->breakaway_ratio > 0; /* the leaf starts at rest */
    m->motor_held = m->braked = 0;
    m->v_ref = 0.0;
    m->theta_q_prev = quantised_angle(m, 0.0);
    sample(m);
    return fmi2OK;
}

fmi2Status model_do_step(FmuInstance *inst, ModelData *m, double h) {
    /* The shared step rule (fmu.h): the step ends on the Ts/10 grid nearest the host's time;
     * a sub-tolerance step integrates nothing. */
    const int64_t n = fmu_grid_periods(inst, m->Ts / SUBSTEPS_PER_SAMPLE, m->n_substeps, h,
                                       MAX_SUBSTEPS_PER_CALL, "integration step Ts/10");
    if (n < 0) return fmi2Error;
    const double dt = m->Ts / SUBSTEPS_PER_SAMPLE;
    const int may_stick = m->breakaway_ratio > 0 || m->F_hold > 0;
    for (int64_t k = 0; k < n; k++) {
        const double v_leaf = m->s[S_V_LEAF], v_motor = m->s[S_V_MOTOR];
        rk4_step(m, dt);
        if (may_stick) stick_or_slip(m, v_leaf, v_motor);
        m->n_substeps++;
        advance_gust(m);
        if (m->n_substeps % SUBSTEPS_PER_SAMPLE == 0) sample(m);
    }
    /* A step that ends on a sample has its true outputs from sample_sensors, on this state and
     * gust (the controller's new command does not enter them) */
    if (n == 0 || m->n_substeps % SUBSTEPS_PER_SAMPLE != 0) update_true_outputs(m);
    for (int j = 0; j < N_STATES; j++) {
        if (!isfinite(m->s[j])) {
            fmu_log(inst, fmi2Error, "the state diverged at t = %g s", model_time(m));
            return fmi2Error;
        }
    }
    return fmi2OK;
}
