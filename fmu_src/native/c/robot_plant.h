/* <Model>Plant for any planar parallel robot: its own state (part of the FMU state, see
 * fmi2_glue.h) and the DAE's entry points, a mirror of fmu_src/robot/simulation.py's
 * PlanarDAE. The robot's sizes and tables come from robot_config.h and its model functions
 * from the CasADi-generated robot_model.c (both written by fmu_src/native/robot_build.py). */
#ifndef FIVEBAR_ROBOT_PLANT_H
#define FIVEBAR_ROBOT_PLANT_H

#include "robot_config.h"
#include "text_format.h"

/* Options a robot_config.h may set (fmu_src/native/plant_contract.py does, for an FMU whose
 * variables are a contract other than fmu_src/robot/interface.py's, e.g. today's
 * FiveBarPlant): RB_CONTRACT 1 leaves the FMI callbacks to another file (contract_plant.c);
 * RB_PARALLEL_DET 1 refuses a state by the parallel slot RB_SLOT_PARALLEL_DET (|det| of
 * Phi_p with unit columns) instead of its smallest singular value; RB_SERIAL_MEASURE 0
 * neither computes nor refuses the serial measure (its output is NaN); RB_START_STEP_LIMIT
 * (when defined) moves the start's guess onto the closure in steps of at most that much
 * (start_path). */
#ifndef RB_CONTRACT
#define RB_CONTRACT 0
#endif
#ifndef RB_PARALLEL_DET
#define RB_PARALLEL_DET 0
#endif
#ifndef RB_SERIAL_MEASURE
#define RB_SERIAL_MEASURE 1
#endif
/* the outputs' slots: the interface's outputs, then |det| of Phi_p with its columns scaled to
 * unit norm (1 without closures): a parallel measure of any square Phi_p, not an output of
 * the interface (for a contract that names it) */
#define RB_SLOT_PARALLEL_DET RB_N_OUTPUTS
#define RB_N_SLOTS (RB_N_OUTPUTS + 1)

typedef enum { /* fmu_src/robot/errors.py's classes */
    RB_OK = 0,
    RB_ERROR,    /* RobotError: bad input, integrator gave up */
    RB_ASSEMBLY, /* AssemblyError: no closure solution, or the assembly mode left */
    RB_SINGULAR  /* SingularConfiguration */
} RbStatus;

typedef struct { /* reduced_terms' tuple; phi_p row-major, det from the elimination */
    double mt[RB_NA * RB_NA], vt[RB_NA], gt[RB_NA], ft[RB_NA], qd[RB_NQ];
    double phi_p[RB_NC_ALLOC * RB_NC_ALLOC], det;
} RbTerms;

/* PlanarDAE's data: plain values, no pointers (the FMU state is a memcpy) */
typedef struct {
    double param[RB_NP]; /* fmu_src.robot.model.parameters(model) order */
    int built; /* every parameter has its built value: the *_built (folded) model runs */
    double length_scale, tolerance, singularity_threshold;
    double time, h, sign; /* sign of det Phi_p: the assembly mode fixed at the start */
    double y[2 * RB_NA];  /* (q_a, q_a') */
    double passive[RB_NC_ALLOC];
    double held[RB_NA];   /* the inputs held over the last step (constraint forces) */
    long internal_steps, rejected_steps;
    double at[RB_N_SLOTS]; /* the output slots at the current communication point */
    /* where and why the last refused step gave up (diagnostics only): its time, its last
     * trial step and how many it tried */
    double refused_t, refused_h;
    int refused_steps;
    double start_residual; /* the closure residual where the start found no assembly */
    RbTerms first; /* the reduced terms there: the next step's first stage (a cache) */
    /* the angle table's cache (codegen.py): the last theta of each angle, its (cos, sin),
     * and how many small turns that pair has had since it was evaluated by libm */
    double theta[RB_NANG_ALLOC], sc[2 * RB_NANG_ALLOC];
    int turns[RB_NANG_ALLOC];
    /* the measures' last right singular vectors (Rayleigh quotient iteration's start) */
    double x_parallel[RB_NC_ALLOC], x_serial[RB_NQ];
} RobotDae;

/* PlanarDAE(model, tolerance, singularity_threshold).initialise(qpos, qvel, start_time)
 * with the given parameter values (checked as with_parameters checks them). qpos: every
 * joint (passive entries: the guess polished onto the closure); qvel: the actuated entries
 * are used. iterations and moved (|q_p - guess| per passive joint) may be NULL. */
RbStatus rb_initialise(RobotDae *d, const double param[RB_NP], const double qpos[RB_NQ],
                       const double qvel[RB_NQ], double tolerance, double threshold,
                       double start_time, int *iterations, double *moved, char *why);
/* PlanarDAE.step: advance by step_size with the inputs u held; on failure d is unchanged */
RbStatus rb_step(RobotDae *d, const double u[RB_NA], double step_size, char *why);
/* PlanarDAE.outputs, computed at each communication point (by rb_initialise and rb_step,
 * which refuse a parallel or a serial singularity there), in the interface's order: q, q',
 * x_E, y_E (phi_E for three or more DOF), Phi, Phi_q q', lambda, kinetic and potential
 * energy, parallel and serial measures; then the slot RB_SLOT_PARALLEL_DET (RB_N_SLOTS) */
const double *rb_outputs(const RobotDae *d);
/* q_a'' at the current communication point with the inputs u (eq. 7 on its reduced terms):
 * RB_OK, or RB_SINGULAR where the reduced mass matrix is singular */
RbStatus rb_accelerations(const RobotDae *d, const double u[RB_NA], double acc[RB_NA]);
/* equilibrated_smallest_singular_value of the rows x cols matrix a (row-major): for a square
 * a from the Gram matrix's eigenvalues and det a (absolute error a few n eps, as an SVD's),
 * by the one-sided Jacobi otherwise or where two singular values are near zero */
double rb_equilibrated_sigma_min(const double *a, int rows, int cols);
/* the same by the one-sided Jacobi alone (absolute error a few n eps) */
double rb_jacobi_sigma_min(const double *a, int rows, int cols);
/* the square n x n measure from a warm vector x (n entries, in/out; zeros: none): the same
 * value as rb_equilibrated_sigma_min, by Rayleigh quotient iteration from x */
double rb_warm_sigma_min(const double *a, int n, double *x);
/* 1 while the model runs its version specialised to the built parameter values */
int rb_specialised(const RobotDae *d);

/* the FMU's model data, the same for the generic callbacks (robot_plant.c) and a
 * contract's (contract_plant.c) */
#if !defined(ROBOT_PLANT_DAE_ONLY)
typedef struct {
    int have_dae; /* built from the parameters on first need (init mode or later) */
    int outputs_valid;
    double start_time;
    RobotDae dae;
} ModelData;
#endif

#endif
