/* <Model>Controller (generic robot): computed torque on the reduced model, its own state.
 *
 * The robot's sizes, partition and names and the value references of every variable group
 * come from the generated robot_config.h (fmu_src/native/robot_controller_config.py), the
 * model functions from the generated robot_model.c (fmu_src/robot/codegen_control.py).
 */
#ifndef ROBOT_CONTROLLER_H
#define ROBOT_CONTROLLER_H

#include "robot_config.h"

#define RC_NP (RC_NQ - RC_NA) /* passive coordinates (= RC_NC) */
#define RC_NP1 (RC_NP > 0 ? RC_NP : 1) /* array sizes: no zero-length arrays in C99 */

typedef struct {
    double time;
    int config_valid; /* the parameters below read from the variables on need */
    double p[RC_NPAR]; /* the controller's own copy of the model parameters */
    double scale; /* length scale of that model [m]: the unit of the Newton tolerances */
    double circle[5]; /* center_x, center_y, radius, rate, phase */
    double kp[RC_NA * RC_NA], kv[RC_NA * RC_NA], ki[RC_NA * RC_NA]; /* row-major */
    double ctrl_min[RC_NA], ctrl_max[RC_NA];
    int integral_on; /* some Ki != 0: do_step advances the integral */
    double integral[RC_NA]; /* z = int(e) dt, part of the FMU state */
    int saturated; /* the last outputs clipped a control at its ctrlrange: z is held */
    /* the start posture (keyframe actuated, passive starts polished) and its mode labels */
    double q_start[RC_NQ];
    double label_a; /* sign det [Phi_q; J_T]: the working mode (with label_p) */
    double label_p; /* sign det Phi_p: the assembly mode */
    double phi_hold; /* the platform angle the reference holds (3 DOF) */
    /* the previous solutions, the Newton starts of the next evaluation */
    int started; /* a first evaluation succeeded (before it: the start posture) */
    double q_ref[RC_NQ]; /* inverse kinematics of the reference */
    double q_meas[RC_NQ]; /* measured actuated + reconstructed passive coordinates */
    int outputs_valid;
} ModelData;

#endif
