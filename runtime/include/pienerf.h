/*
 * pienerf runtime C API: load a reduced elastodynamic model and step it live.
 *
 * Build:  cargo build --release -p pienerf-runtime --features capi
 * Link:   cc app.c -Iruntime/include target/release/libpienerf_runtime.a -lm -lpthread -ldl
 *         (or -lpienerf_runtime against the shared library in target/release/)
 *
 * Conventions
 *  - int results: PIEN_OK (0) on success, a non-zero PIEN_E_* code on error. Pointer results:
 *    NULL on error. After an error pien_last_error() returns a one-line message (thread-local,
 *    valid until the next call on the same thread; "" when there was none; never NULL).
 *  - No panic or exception crosses the boundary (a library bug reports PIEN_E_INTERNAL).
 *  - Units: positions in scene units (world axes, +y up), forces in N, gravity in m/s^2,
 *    time in s. The ground is the plane y = height.
 *  - A simulator keeps its own reference to the model: the model may be freed after
 *    pien_sim_new. A handle may be used from any thread, but not from two at once.
 *  - The documentation of each function is in runtime/src/capi/mod.rs and docs/EMBEDDING.md.
 */
#ifndef PIENERF_H
#define PIENERF_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define PIEN_OK 0
#define PIEN_E_INVALID 1
#define PIEN_E_IO 2
#define PIEN_E_NUMERICAL 3
#define PIEN_E_INTERNAL 4

typedef struct PienModel PienModel;
typedef struct PienSim PienSim;

const char *pien_last_error(void);

PienModel *pien_model_load(const char *path);
void pien_model_free(PienModel *m);

PienSim *pien_sim_new(const PienModel *m, double dt);
void pien_sim_free(PienSim *s);

int pien_sim_set_gravity(PienSim *s, double gx, double gy, double gz);
int pien_sim_set_ground(PienSim *s, double height);
int pien_sim_remove_ground(PienSim *s);
int pien_sim_set_damping(PienSim *s, double alpha, double beta);
int pien_sim_apply_force(PienSim *s, const double point[3], const double force[3]);
int pien_sim_clear_forces(PienSim *s);
int64_t pien_sim_grab(PienSim *s, const double point[3]);
int pien_sim_move_grab(PienSim *s, int64_t id, const double target[3]);
int pien_sim_release(PienSim *s, int64_t id);
int pien_sim_reset(PienSim *s);
int pien_sim_step(PienSim *s, int steps);

double pien_sim_time(const PienSim *s);
size_t pien_sim_ip_count(const PienSim *s);
int pien_sim_ip_positions(const PienSim *s, double *xyz, size_t n); /* 3n doubles */
int pien_sim_point(const PienSim *s, const double rest[3], double position[3], double f[9]);

#ifdef __cplusplus
}
#endif

#endif /* PIENERF_H */
