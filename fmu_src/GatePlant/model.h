/* GatePlant: the automatic sliding gate with its drive, in the gate's linear frame.
 *
 * Frame and units: see system/plant.py (the variable table, the one source of truth) and
 * docs/plant.md. x is the leaf travel from the open position, positive when closing; forces in N,
 * speeds in m/s; motor quantities are referred to the leaf with tau = r_pinion / gear_ratio.
 *
 * The fields of the first three blocks are the FMI variables (names as in the variable table;
 * Booleans stored as int); the generated variables.c maps value references onto them.
 */
#ifndef GATEPLANT_MODEL_H
#define GATEPLANT_MODEL_H

#include <stdint.h>
#include "rng.h"

/* The continuous states, integrated at Ts / SUBSTEPS_PER_SAMPLE. */
enum { S_X_MOTOR, S_V_MOTOR, S_X_LEAF, S_V_LEAF, S_CURRENT, N_STATES };

#define SUBSTEPS_PER_SAMPLE 10

/* Longest transport delay of the reported current, in samples Ts (torque_report_delay). */
#define REPORT_DELAY_MAX_SAMPLES 2048

/* OBSTACLE_* (the obstacle parameter) and FAULT_* (fault_kind, docs/plant.md), generated from
 * system/plant.py. */
#include "gateplant_params.h"

typedef struct {
    /* parameters */
    double m_leaf;
    double J_motor;
    double r_pinion;
    double gear_ratio;
    double efficiency;
    double K_t;
    int rigid_drivetrain;
    double k_drive;
    double d_drive;
    double mu_roll;
    double b_leaf;
    double b_motor;
    double v_coulomb;
    double ripple_amplitude;
    double ripple_wavelength;
    double mass_variation;
    double friction_variation;
    double stroke;
    double v_max;
    double t_ramp;
    double a_decel;
    double v_creep;
    double creep_distance;
    double Ts;
    double Kp;
    double Ki;
    double i_max;
    double T_current;
    double speed_slew_limit;
    int noise_enabled;
    int seed;
    double sigma_current;
    int resolver_bits;
    double sigma_speed;
    double sigma_accel;
    double vibration_rms;
    double vibration_frequency;
    double vibration_damping;
    int obstacle;
    double x_obstacle;
    double k_stiff;
    double d_stiff;
    double k_bumper;
    double bumper_travel;
    double d_bumper;
    double stop_decel;
    int reverse_enabled;
    double reverse_delay;
    double reverse_speed;
    double reverse_distance;
    int fault_kind;             /* injected sensor fault, FAULT_* below */
    double fault_time;
    double fault_duration;
    double fault_period;
    double accel_range;
    double current_spike;
    double resolver_glitch;
    double torque_report_lag;   /* first-order filter of the reported current [s] */
    double torque_report_delay; /* transport delay of the reported current [s] */
    double speed_report_delay;  /* transport delay of the reported speed [s] */
    double accel_lag;           /* first-order anti-aliasing filter of the accelerometer [s] */
    double sensor_period;       /* sample-and-hold period of the reported sensors [s]; 0: Ts */
    double F_external;          /* constant external force on the leaf, + closing [N] */
    double gust_rms;            /* rms of the gusts on top of F_external [N]; 0: none */
    double gust_bandwidth;      /* corner frequency of the gusts' first-order spectrum [Hz] */
    double gust_admittance;     /* corner of the leaf's aerodynamic admittance [Hz]; 0: none */
    double drag_force;          /* resisting force of the drag zone [N]; 0: none */
    double drag_start;          /* the drag zone: drag_start <= x_leaf < drag_end [m] */
    double drag_end;
    double breakaway_ratio;     /* static over Coulomb friction of the leaf; 0: no stick state */
    double v_stribeck;          /* Stribeck speed of the friction's excess over Coulomb [m/s] */
    double k_endstop;           /* stiffness of the end stops at 0 and stroke [N/m]; 0: none */
    double d_endstop;           /* their damping [N s/m] */
    double V_supply;            /* supply voltage of the power stage [V]; 0: no supply limit */
    double R_winding;           /* winding resistance [Ohm] */
    double brake_torque;        /* holding torque of the brake on the motor shaft [N m]; 0: none */
    double brake_speed;         /* the drive, off, engages the brake below this leaf speed [m/s] */
    double wind_speed;          /* mean wind speed, + pushes closed along the travel [m/s] */
    double leaf_area;           /* the leaf's face [m2] */
    double cd_normal;           /* force coefficient normal to the leaf */
    double cd_along;            /* force coefficient along the travel */

    /* inputs */
    int stop;

    /* outputs */
    double i_meas;
    double omega_meas;
    double a_meas;
    double x_meas;
    double x_leaf;
    double v_true;
    double a_true;
    double omega_true;
    double F_contact;
    double v_ref;
    double i_cmd;
    double T_cmd;
    double m_leaf_actual;
    double friction_factor;
    double F_wind;              /* F_external plus the gust of this instant [N] */
    double F_drag;              /* the drag zone's force against the motion [N] */
    double F_endstop;           /* the end stops' force on the leaf, + closing [N] */
    double F_friction;          /* the leaf's Coulomb or static friction, + against closing [N] */
    int closed;
    int stopped;
    int stuck;                  /* the leaf (rigid: the drivetrain) is held by static friction */
    int braked;                 /* the brake is engaged */

    /* internal state */
    double s[N_STATES];         /* x_m [m], v_m [m/s], x_l [m], v_l [m/s], i [A] */
    int64_t n_substeps;         /* integration steps done since initialization */
    double tau;                 /* transmission ratio [m/rad] */
    double m_motor;             /* reflected motor mass J_motor / tau^2 [kg] */
    /* Products of parameters that every evaluation of the derivatives forms, formed once at
     * initialisation as the equations group them (left to right), so the terms are bit for bit
     * those of the equations as written in docs/plant.md */
    double F_roll_gain;         /* mu_roll m_leaf_actual g f [N] */
    double F_motor_gain;        /* efficiency K_t [N m/A] */
    double b_leaf_f, b_motor_f; /* b_leaf f, b_motor f [N s/m] */
    double m_rigid;             /* m_motor + m_leaf_actual, the rigid drivetrain's mass [kg] */
    double v_saturated;         /* tanh(v / v_coulomb) is +-1 to the last bit beyond it [m/s] */
    double ripple_inverse;      /* 1 / ripple_wavelength if a power of two (exact), else 0 [1/m] */
    /* The derivatives update_true_outputs took at the state of integration step ds_substep: the
     * next RK4 step's first stage, but for the current's, which the controller's command changes */
    double ds[N_STATES];
    int64_t ds_substep;
    /* The drive's limits (docs/plant.md, "The drive's limits"), formed at initialisation */
    double stribeck_excess;     /* breakaway_ratio - 1 while the stick state is on, else 0 */
    double v_stribeck_cut;      /* beyond it exp(-(v/v_stribeck)^2) no longer moves the sum [m/s] */
    double F_guide;             /* the wind's normal load times mu_roll f, on the guides [N] */
    double F_steady;            /* F_external plus the wind's along-travel load [N] */
    double i_supply;            /* V_supply / R_winding [A] */
    double emf_current;         /* K_t / (R_winding tau): current lost per m/s of motor speed [A s/m] */
    double F_hold;              /* brake_torque / tau, the brake's force along the travel [N] */
    int motor_held;             /* two-mass drivetrain: the brake holds the motor at rest */
    double i_applied;           /* current command held by the current loop this sample [A] */
    double integrator;          /* PI integral state [A] */
    double omega_control;       /* speed feedback the controller used last [rad/s] */
    double omega_previous;      /* previous sample of omega_meas [rad/s] */
    double omega_previous2;     /* the sample of omega_meas before that [rad/s] */
    double theta_q_prev;        /* previous quantised resolver angle [rad] */
    double vib[2];              /* rolling vibration resonator, unit variance: y(k-1), y(k-2) */
    double vib_a1, vib_a2, vib_gain;
    int drive_on;
    int reversing;
    double t_stop, v_stop0, x_reverse0;
    int64_t fault_k_start;      /* first sample index of the fault window */
    int64_t fault_k_end;        /* first sample index after the fault window */
    int64_t fault_k_period;     /* samples between spikes or lost samples; 0: one event */
    double fault_stuck_value;   /* accelerometer reading frozen at the start of the window */
    double report_filter_gain;  /* 1 - exp(-Ts / torque_report_lag); 0: no filter */
    double report_filtered;     /* the filtered current [A] */
    int64_t report_delay_samples;
    double report_ring[REPORT_DELAY_MAX_SAMPLES]; /* the filtered current of the last samples */
    double accel_filter_gain;   /* 1 - exp(-Ts / accel_lag); 0: no filter */
    double accel_filtered;      /* the filtered acceleration [m/s2] */
    int64_t speed_delay_samples;
    double speed_ring[REPORT_DELAY_MAX_SAMPLES]; /* the speed readings of the last samples */
    int64_t report_hold_samples; /* samples Ts per reported sample (sensor_period / Ts) */
    double reported[4];         /* the readings last reported: i, omega, a, x */
    Rng rng;
    double gust;                /* the gust on the leaf of the current integration step [N] */
    double gust_free;           /* the free-stream gust before the leaf's admittance [N] */
    double gust_a, gust_b;      /* the free stream's exact discretisation: g' = a g + b w, w ~ N(0, 1) */
    double gust_c;              /* the admittance's first-order filter gain per step; 1: none */
    Rng gust_rng;               /* the gusts' own stream, so that they change nothing else */
} ModelData;

#endif
