/* Interface between the generic FMI 2.0 runtime (fmi2_runtime.c) and a generated model (model.c).
 *
 * All Real variables live in one array r[], indexed by value reference, in blocks:
 *   [ parameters | calculated parameters | states | derivatives | inputs | outputs | locals ]
 * The generated model provides the sizes, the start values and the equations.
 */
#ifndef PYIDAPBC_MODEL_H
#define PYIDAPBC_MODEL_H

typedef struct {
    const char *guid;
    const char *model_name;
    int np;   /* independent parameters */
    int ncp;  /* calculated parameters */
    int nx;   /* continuous states */
    int nu;   /* inputs */
    int ny;   /* outputs that are not states */
    int nw;   /* local (auxiliary) variables */
    const double *start;    /* start values of parameters, states and inputs, in r[] order */
    const double *nominal;  /* nominal values of the states */
    const char *const *names; /* variable names, by value reference */
    const int *start_calculated; /* per state: start value computed from parameters */
} ModelInfo;

extern const ModelInfo MODEL_INFO;

/* calculated parameters from independent ones */
void model_parameters(const double *p, double *cp);
/* start values of the states whose start is bound to parameters (others untouched) */
void model_start(const double *p, double *x);
/* derivatives dx = F(t, x, u, p) */
void model_rhs(double t, const double *x, const double *u, const double *p, double *dx);
/* derivatives, outputs and locals */
void model_eval(double t, const double *x, const double *u, const double *p,
                double *dx, double *y, double *w);
/* Jacobian of (dx, y, w) with respect to (x, u), row-major, (nx+ny+nw) x (nx+nu) */
void model_jacobian(double t, const double *x, const double *u, const double *p, double *jac);

#endif
