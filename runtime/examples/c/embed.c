/*
 * Embedding pienerf from C: load a model, drop it on a floor, push it and drag a point, and
 * write the IPs' final world positions.
 *
 *   cargo build --release -p pienerf-runtime --features capi
 *   cc runtime/examples/c/embed.c -Iruntime/include target/release/libpienerf_runtime.a \
 *      -lm -lpthread -ldl -o embed
 *   ./embed out/spot.pien positions.bin
 *
 * positions.bin holds 3 n little-endian doubles (x0 y0 z0 x1 ...), scene units.
 */
#include <stdio.h>
#include <stdlib.h>

#include "pienerf.h"

static int fail(const char *what) {
    fprintf(stderr, "error: %s: %s\n", what, pien_last_error());
    return 1;
}

int main(int argc, char **argv) {
    if (argc != 3) {
        fprintf(stderr, "usage: %s MODEL(.pien|.h5) OUT.bin\n", argv[0]);
        return 2;
    }
    PienModel *model = pien_model_load(argv[1]);
    if (!model) return fail("loading the model");
    PienSim *sim = pien_sim_new(model, 1.0 / 240.0);
    pien_model_free(model); /* the simulator keeps its own reference */
    if (!sim) return fail("creating the simulator");

    size_t n = pien_sim_ip_count(sim);
    double *xyz = malloc(3 * n * sizeof(double));
    if (!xyz || pien_sim_ip_positions(sim, xyz, n)) return fail("reading positions");
    double lowest = xyz[1], top[3] = {xyz[0], xyz[1], xyz[2]};
    for (size_t k = 0; k < n; k++) {
        if (xyz[3 * k + 1] < lowest) lowest = xyz[3 * k + 1];
        if (xyz[3 * k + 1] > top[1]) { top[0] = xyz[3 * k]; top[1] = xyz[3 * k + 1]; top[2] = xyz[3 * k + 2]; }
    }

    /* Gravity, a floor just below the object, a push on the top point, then a drag upward. */
    const double push[3] = {20.0, 0.0, 0.0};
    if (pien_sim_set_gravity(sim, 0.0, -9.81, 0.0) || pien_sim_set_ground(sim, lowest - 0.01) ||
        pien_sim_apply_force(sim, top, push) || pien_sim_step(sim, 24))
        return fail("stepping with a force");
    if (pien_sim_clear_forces(sim)) return fail("clearing forces");
    int64_t grab = pien_sim_grab(sim, top);
    if (grab < 0) return fail("grabbing");
    const double target[3] = {top[0], top[1] + 0.2, top[2]};
    if (pien_sim_move_grab(sim, grab, target) || pien_sim_step(sim, 24) ||
        pien_sim_release(sim, grab) || pien_sim_step(sim, 12))
        return fail("dragging");

    if (pien_sim_ip_positions(sim, xyz, n)) return fail("reading positions");
    FILE *out = fopen(argv[2], "wb");
    if (!out || fwrite(xyz, sizeof(double), 3 * n, out) != 3 * n || fclose(out))
        return fail("writing the output");
    printf("%zu IPs, t = %.4f s, top point from (%.3f, %.3f, %.3f)\n", n, pien_sim_time(sim),
           top[0], top[1], top[2]);
    free(xyz);
    pien_sim_free(sim);
    return 0;
}
