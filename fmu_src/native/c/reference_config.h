/* The reference parameters both the controller and the trajectory FMU declare
 * (fmu_src/model/reference_parameters.py): reference_kind and the waypoints. Compiled into
 * each of the two FMUs against its own generated model_config.h (the vr_ names are the same).
 */
#ifndef FIVEBAR_REFERENCE_CONFIG_H
#define FIVEBAR_REFERENCE_CONFIG_H

#include "fmi2_glue.h"

/* reference_kind: reference.KINDS in order */
enum { KIND_CIRCLE, KIND_WAYPOINTS, KIND_JOINT, KIND_EXTERNAL };

/* reference_from_values without the circle: the kind and, for 'waypoints' and 'joint', the
 * path of the waypoint parameters (path->n = 0 otherwise) */
FbStatus read_path(const ModelInstance *m, int *kind, WaypointPath *path, char *why);

#endif
