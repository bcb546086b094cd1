/*
 * A whole trajectory in one call from Python (ctypes): `steps` RK4 steps of the generated model,
 * input u[k] held over step k, every state stored. Built per model by bench/run.py with
 * -DMODEL_HEADER='"<model>.h"' -DMODEL_RK4=<model>_rk4 -DMODEL_NX=<MODEL>_NX -DMODEL_NU=<MODEL>_NU.
 */
#include MODEL_HEADER

/* traj[k * NX + i] = state i after step k + 1 (the layout of CasADi's mapaccum output, NX x steps). */
void bench_trajectory(const double *x0, const double *u, const double *p, double dt, int steps, double *traj)
{
    const double *x = x0;
    for (int k = 0; k < steps; ++k) {
        double *next = traj + (long)k * MODEL_NX;
        MODEL_RK4(x, u + (long)k * MODEL_NU, p, dt, next);
        x = next;
    }
}
