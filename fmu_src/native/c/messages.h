/* Every message the native FMUs log, in one place (the pythonfmu FMUs' wording, exactly).
 *
 * Templates are expanded by format_message (text_format.c) with Python-like fields:
 *   {r} a double as Python's repr (0.001, 1e-05, nan, 2.0)
 *   {gN} a double as Python's format(x, ".Ng") (N = 3, 4, 6, 9, 12)
 *   {s} a string, {q} a string as Python's repr ('up'), {d} an int.
 * The comment on each names the Python code it mirrors; change both together.
 */
#ifndef FIVEBAR_MESSAGES_H
#define FIVEBAR_MESSAGES_H

/* fmu_src/fmi_glue.py, ModelSlave.parameter_setter */
#define MSG_FIXED_PARAMETER \
    "{s}: parameter {s} is fixed and cannot be set after initialisation; set it before " \
    "fmi2ExitInitializationMode (or reset the instance)"
/* fmu_src/fmi_glue.py, ModelSlave's FMI entry points (pythonfmu's own base class raised, and
 * its wrapper answered with fmi2Fatal) */
#define MSG_SET_OUTPUT "{s}: variable {s} is an output and cannot be set"
#define MSG_UNKNOWN_VR "{s}: value reference {d} is not a {s} variable of this FMU"
#define MSG_NOT_ALLOWED "{s}: {s} is not allowed in the current state of the instance ({s})"
#define MSG_STRING_TOO_LONG "{s}: the value of {s} is longer than {d} characters"
#define MSG_STATE_BLOB "{s}: fmi2DeSerializeFMUstate: the {d} bytes are not a state of this FMU"

/* fmu_src/model/parameters.py, FiveBarParameters.__post_init__ */
#define MSG_PARAMETER_NOT_FINITE "parameter {s} = {r} is not finite; give a finite value in {s}"
#define MSG_PARAMETER_NOT_POSITIVE "parameter {s} = {r} {s} must be positive"
#define MSG_PARAMETER_NEGATIVE "parameter {s} = {r} {s} must not be negative"

/* fmu_src/model/kinematics.py: _circle_intersection, _no_intersection and their callers */
#define MSG_NO_INTERSECTION \
    "distance {g6} m is outside [{g6}, {g6}] m, so the links cannot close; choose angles or a " \
    "tip position inside the workspace"
#define MSG_COINCIDE \
    "{s}: the two points coincide, the branch point where both chains fold onto each other; " \
    "the closure does not determine the configuration there"
#define MSG_ELBOWS_AT "elbows at th11 = {g6} rad, th21 = {g6} rad"
#define MSG_TIP_FROM_BASE "tip ({g6}, {g6}) m from the base of chain {d}"
#define MSG_NEWTON_FAILED \
    "no assembly found near the passive guesses th12 = {g6}, th22 = {g6} rad for th11 = {g6}, " \
    "th21 = {g6} rad (closure residual {g3} m)"

/* fmu_src/model/simulation.py, FiveBarDAE */
#define MSG_TOLERANCE "integrator tolerance = {r} must be a positive number"
#define MSG_SINGULARITY_THRESHOLD "singularity_threshold = {r} must lie in [1e-6, 1)"
#define MSG_START_NOT_FINITE "start value {s} = {r} is not finite"
#define MSG_BRANCH_POINT \
    "the branch point (both chains fold onto each other: elbows {g3} m apart)"
#define MSG_PARALLEL_SINGULARITY "a parallel singularity (distal links aligned)"
#define MSG_SINGULARITY \
    "at t = {g6} s the mechanism reached {s}: |sin(theta12 - theta22)| = {g3} < " \
    "singularity_threshold = {g6}; passive rates are not determined there. Reduce the torques " \
    "or change the trajectory so that it stays clear of it"
/* FiveBarDAE.step and FiveBarDAE._refused_step: why a step was refused, said as it is */
#define MSG_STEP_BELOW_RESOLUTION \
    "communication step {g3} s at t = {g9} s is below the integrator's time resolution there " \
    "({g3} s = 1e-12 x max(1 s, |t|)); take a communication step of at least {g3} s"
#define MSG_GRIND \
    "the integrator needed internal steps below {g3} s ({d} in this communication step) to " \
    "meet tolerance {g6}"
#define MSG_TORQUE_BEYOND_PHYSICAL \
    "at t = {g9} s the input torque (tau1 = {g3} N.m, tau2 = {g3} N.m) is beyond any " \
    "physical range (above 1e+09 N.m): {s}. Check the torques sent to the plant (the " \
    "controller's gains, its tau_max)"
#define MSG_NEAR_BELOW "below 0.05"
#define MSG_NEAR_LOST "and the assembly is lost at this state"
#define MSG_AT_SINGULARITY \
    "at t = {g9} s {s}: the motion is at a singularity of the dynamics " \
    "(|sin(theta12 - theta22)| = {g3}, {s}); reduce the torques or change the trajectory so " \
    "that it stays clear of it"
#define MSG_ACCELERATION_SIZE "{g3} rad/s^2"
#define MSG_ACCELERATION_NOT_FINITE "non-finite values"
#define MSG_ACCELERATION_BEYOND_PHYSICAL \
    "at t = {g9} s the torques tau1 = {g3} N.m, tau2 = {g3} N.m give joint accelerations of " \
    "{s}, beyond any physical range (above 1e+09 rad/s^2): {s}. Check the torques and the " \
    "plant's masses and inertias"
#define MSG_TOO_MANY_INTERNAL_STEPS \
    "at t = {g9} s the communication step of {g3} s needs more than 100000 internal steps (of " \
    "about {g3} s) to meet tolerance {g6}; take a shorter communication step"
#define MSG_TOO_FAST_FOR_TOLERANCE \
    "at t = {g9} s {s}, clear of any singularity (|sin(theta12 - theta22)| = {g3}) with joint " \
    "accelerations of {g3} rad/s^2: the motion changes faster than the tolerance can follow; " \
    "loosen tolerance or check the inputs"
#define MSG_INPUT_NOT_FINITE \
    "input {s} = {r} N.m is not finite at t = {g6} s; check the controller's output"
#define MSG_STEP_SIZE "communication step {r} s must be positive and finite"
#define MSG_START_REPORT \
    "{s}: consistent start: assembly mode '{s}' (sin(theta22 - theta12) {s} 0); passive angles " \
    "theta12 = {g12} rad (guess moved by {g3} rad), theta22 = {g12} rad (moved by {g3} rad) " \
    "after {d} Newton iterations from the nearest closed-form assembly; passive rates " \
    "omega12 = {g6}, omega22 = {g6} rad/s from Phi_q q' = 0"

/* fmu_src/plant_slave.py */
#define MSG_PLANT_INIT "{s}: cannot initialise the plant: {s}"
#define MSG_PLANT_NOT_FOLLOWING \
    "{s}: doStep at t = {r} s but the plant is at t = {r} s; communication points must follow " \
    "each other"
#define MSG_PLANT_STEP_FAILED "{s}: step from t = {g6} s failed: {s}"

/* fmu_src/model/reference.py */
#define MSG_REFERENCE_NOT_FINITE "reference parameter {s} = {r} is not finite"
#define MSG_REFERENCE_RADIUS "reference radius = {r} m must not be negative"
#define MSG_WORKING_MODE "{s} = {q} must be one of ('left', 'right')"
#define MSG_SERIAL_SINGULARITY \
    "chain {d} is stretched or folded (serial singularity) on the reference; move the " \
    "reference away from the workspace boundary"
#define MSG_REFERENCE_LEAVES \
    "the reference circle (centre ({r}, {r}) m, radius {r} m) leaves the workspace at ({g4}, " \
    "{g4}) m: {s}"
#define MSG_REFERENCE_SINGULAR \
    "the reference reaches a parallel singularity at ({g4}, {g4}) m (|sin(theta12 - theta22)| " \
    "= {g3}); move or shrink the circle"
#define MSG_REFERENCE_MODE_CHANGE \
    "the reference changes assembly mode at ({g4}, {g4}) m; move or shrink the circle"

/* fmu_src/model/trajectory.py and reference.py's paths */
#define MSG_WAYPOINT_NOT_FINITE \
    "waypoint {d} has a non-finite value {r}; give finite times and coordinates"
#define MSG_WAYPOINT_ORDER \
    "waypoint {d} arrives at t = {r} s, not after waypoint {d} (t = {r} s); arrival times must " \
    "increase"
#define MSG_WAYPOINT_TASK "waypoint {d} (t = {g4} s, x = {g4} m, y = {g4} m)"
#define MSG_WAYPOINT_JOINT "waypoint {d} (t = {g4} s, theta11 = {g4} rad, theta21 = {g4} rad)"
#define MSG_PATH_AT_TASK "the path at t = {g4} s (x = {g4} m, y = {g4} m)"
#define MSG_PATH_AT_JOINT "the path at t = {g4} s (theta11 = {g4} rad, theta21 = {g4} rad)"
#define MSG_PATH_OUTSIDE \
    "{s} is outside the workspace of chain {d}: it is {g4} m from the chain's base, which " \
    "reaches {g4} to {g4} m; move the point or change the path"
#define MSG_PATH_NOT_ASSEMBLED "{s} cannot be assembled: {s}"
#define MSG_PATH_SINGULAR \
    "{s} is at a parallel singularity (|sin(theta12 - theta22)| = {g3}, below {g3}); move the " \
    "path away from it"
#define MSG_PATH_MODE_CHANGE \
    "{s}: the path changes assembly mode there (it crosses a parallel singularity); move the " \
    "path away from it"

/* fmu_src/model/control.py */
#define MSG_GAIN_NOT_FINITE \
    "gain {s} = {r} is not finite; set a finite gain or run `fivebar design`"
#define MSG_MEASUREMENT_NOT_FINITE "measurement {s} = {r} is not finite; check the plant"
#define MSG_MEASURED_SINGULAR \
    "measured posture th11 = {g6}, th21 = {g6} rad is at a parallel singularity " \
    "(|sin(theta12 - theta22)| = {g3}): the passive angles cannot be reconstructed reliably " \
    "there"

/* fmu_src/controller_slave.py */
#define MSG_ASSEMBLY_MODE "assembly_mode = {q} must be 'up' or 'down'"
#define MSG_CONTROLLER_NOT_FINITE "parameter {s} = {r} is not finite"
#define MSG_TAU_MAX "tau_max = {r} N.m must not be negative (0 = no saturation)"
#define MSG_CONTROLLER_THRESHOLD "singularity_threshold = {r} must lie in (0, 1)"
#define MSG_MODES_DISAGREE \
    "working modes ({s}, {s}) put the reference in assembly mode '{s}' but assembly_mode = " \
    "'{s}': the robot cannot track it without crossing a singularity; make them agree"
#define MSG_REFERENCE_KIND \
    "reference_kind = {q} must be one of ('circle', 'waypoints', 'joint', 'external')"
#define MSG_WAYPOINT_COUNT \
    "waypoint_count = {r} must be a whole number from 1 to {d} for reference_kind = {q}; set " \
    "the waypoint_* parameters or build with --reference FILE"
#define MSG_EXTERNAL_NOT_FINITE \
    "external reference input {s} = {r} is not finite; connect it to a trajectory (e.g. " \
    "FiveBarTrajectory's outputs)"
#define MSG_CONTROLLER_SETUP "{s}: invalid controller set-up: {s}"
#define MSG_CONTROLLER_AT "{s}: at t = {g6} s: {s}"
#define MSG_FAULT \
    "{s}: injected fault at t = {g6} s (fault_time = {r} s): torques are NaN"
#define MSG_CONTROLLER_BAD_STEP \
    "{s}: doStep(t = {r} s, h = {r} s): the time must be finite and the step positive"
#define MSG_CONTROLLER_NOT_FOLLOWING \
    "{s}: doStep at t = {r} s but the controller is at t = {r} s; communication points must " \
    "follow each other"
/* fmu_src/trajectory_slave.py */
#define MSG_TRAJECTORY_EXTERNAL \
    "reference_kind = 'external' is the controller's: this FMU generates the reference; " \
    "choose 'circle', 'waypoints' or 'joint'"
#define MSG_TRAJECTORY_SETUP "{s}: invalid trajectory set-up: {s}"
#define MSG_TRAJECTORY_NOT_FOLLOWING \
    "{s}: doStep at t = {r} s but the trajectory is at t = {r} s; communication points must " \
    "follow each other"
/* native only: resources/gains.json is read by C here (the Python slave reads it with json) */
#define MSG_GAINS_FILE "{s}: cannot read the default gains from {s}: {s}"

#endif
