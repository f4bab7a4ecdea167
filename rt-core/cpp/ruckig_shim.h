/*
 * ndap's C ABI over ruckig's C++ core with compile-time DoFs.
 *
 * Why a shim of our own: the `ruckig` crate's Rust wrapper uses the dynamic
 * DoF core (`ruckig::Ruckig<0>`, std::vector) and converts Vec <-> std::vector
 * on every call, which allocates about 15 times per update(). The real-time
 * rules forbid allocation on the servo path, so we instantiate the fixed-size
 * core (`ruckig::Ruckig<7>` / `ruckig::Ruckig<2>`, std::array) behind this small
 * C ABI, and read and write only caller-owned arrays.
 *
 * Contract for every function below:
 *  - Creation allocates (once, at start-up). reset/update/brake never allocate
 *    and never throw: every C++ exception is caught inside the shim and
 *    reported as NDAP_RUCKIG_EXCEPTION, because unwinding across an
 *    `extern "C"` boundary into Rust is undefined behaviour.
 *  - Array arguments point to exactly DOFS doubles (7 or 2, from the name).
 *  - Output arrays are written only when the return value is
 *    NDAP_RUCKIG_WORKING or NDAP_RUCKIG_FINISHED; on an error they are left
 *    untouched, so a caller can never forward a half-computed (or NaN) command.
 *  - A handle is not thread-safe: use it from one thread at a time.
 */
#ifndef NDAP_RUCKIG_SHIM_H
#define NDAP_RUCKIG_SHIM_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Return codes: ruckig::Result values unchanged, plus shim-specific codes
 * far below ruckig's range so they can never collide with a future one. */
#define NDAP_RUCKIG_WORKING 0
#define NDAP_RUCKIG_FINISHED 1
#define NDAP_RUCKIG_ERROR (-1)
#define NDAP_RUCKIG_ERROR_INVALID_INPUT (-100)
#define NDAP_RUCKIG_ERROR_TRAJECTORY_DURATION (-101)
#define NDAP_RUCKIG_ERROR_POSITIONAL_LIMITS (-102)
#define NDAP_RUCKIG_ERROR_ZERO_LIMITS (-104)
#define NDAP_RUCKIG_ERROR_EXECUTION_TIME_CALCULATION (-110)
#define NDAP_RUCKIG_ERROR_SYNCHRONIZATION_CALCULATION (-111)
#define NDAP_RUCKIG_EXCEPTION (-1000)     /* a C++ exception was caught in the shim */
#define NDAP_RUCKIG_NULL_ARGUMENT (-1001) /* a required pointer was NULL */

/* Optional extra output of an update (pass NULL if not needed). */
typedef struct NdapRuckigInfo {
    double trajectory_duration; /* [s] duration of the trajectory being followed */
    double time;                /* [s] time along that trajectory after this update */
    int32_t new_calculation;    /* 1 if this update computed a new trajectory */
} NdapRuckigInfo;

typedef struct NdapRuckig7 NdapRuckig7;
typedef struct NdapRuckig2 NdapRuckig2;

/* Returns NULL if delta_time is not finite and > 0, or if allocation fails. */
NdapRuckig7* ndap_ruckig7_create(double delta_time);
void ndap_ruckig7_destroy(NdapRuckig7* handle); /* NULL is a no-op */
/* Forget the cached trajectory: the next update recalculates from its input. */
void ndap_ruckig7_reset(NdapRuckig7* handle);
/*
 * One control cycle in position control. The caller passes the full current
 * state every cycle (normally the previous cycle's new_* outputs). min_velocity
 * and min_acceleration may be NULL, meaning -max_velocity and -max_acceleration.
 */
int32_t ndap_ruckig7_update(NdapRuckig7* handle,
                            const double* current_position, const double* current_velocity,
                            const double* current_acceleration,
                            const double* target_position, const double* target_velocity,
                            const double* target_acceleration,
                            const double* max_velocity, const double* max_acceleration,
                            const double* max_jerk,
                            const double* min_velocity, const double* min_acceleration,
                            double* new_position, double* new_velocity, double* new_acceleration,
                            NdapRuckigInfo* info);
/*
 * One control cycle of a stop within limits: ruckig's velocity-control
 * interface with target velocity 0 and target acceleration 0. Velocity limits
 * and positions do not constrain it (only acceleration and jerk do); the
 * position keeps integrating and comes to rest. min_acceleration may be NULL.
 */
int32_t ndap_ruckig7_brake(NdapRuckig7* handle,
                           const double* current_position, const double* current_velocity,
                           const double* current_acceleration,
                           const double* max_acceleration, const double* max_jerk,
                           const double* min_acceleration,
                           double* new_position, double* new_velocity, double* new_acceleration,
                           NdapRuckigInfo* info);

/* The same five functions for two DoFs (the gantry2 XY stage). */
NdapRuckig2* ndap_ruckig2_create(double delta_time);
void ndap_ruckig2_destroy(NdapRuckig2* handle);
void ndap_ruckig2_reset(NdapRuckig2* handle);
int32_t ndap_ruckig2_update(NdapRuckig2* handle,
                            const double* current_position, const double* current_velocity,
                            const double* current_acceleration,
                            const double* target_position, const double* target_velocity,
                            const double* target_acceleration,
                            const double* max_velocity, const double* max_acceleration,
                            const double* max_jerk,
                            const double* min_velocity, const double* min_acceleration,
                            double* new_position, double* new_velocity, double* new_acceleration,
                            NdapRuckigInfo* info);
int32_t ndap_ruckig2_brake(NdapRuckig2* handle,
                           const double* current_position, const double* current_velocity,
                           const double* current_acceleration,
                           const double* max_acceleration, const double* max_jerk,
                           const double* min_acceleration,
                           double* new_position, double* new_velocity, double* new_acceleration,
                           NdapRuckigInfo* info);

#ifdef __cplusplus
}
#endif

#endif /* NDAP_RUCKIG_SHIM_H */
