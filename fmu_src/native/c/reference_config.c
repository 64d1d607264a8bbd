/* reference_parameters.py's reading of reference_kind and the waypoint parameters. */
#include <math.h>
#include <string.h>

#include "messages.h"
#include "reference_config.h"

/* waypoint_<column>[k], k = 1..FB_MAX_WAYPOINTS (trajectory.MAX_WAYPOINTS = 8) */
typedef char assert_eight_waypoints[FB_MAX_WAYPOINTS == 8 ? 1 : -1];
static const fmi2ValueReference WP_T[FB_MAX_WAYPOINTS] = {vr_waypoint_t_1, vr_waypoint_t_2, vr_waypoint_t_3, vr_waypoint_t_4, vr_waypoint_t_5, vr_waypoint_t_6, vr_waypoint_t_7, vr_waypoint_t_8};
static const fmi2ValueReference WP_X[FB_MAX_WAYPOINTS] = {vr_waypoint_x_1, vr_waypoint_x_2, vr_waypoint_x_3, vr_waypoint_x_4, vr_waypoint_x_5, vr_waypoint_x_6, vr_waypoint_x_7, vr_waypoint_x_8};
static const fmi2ValueReference WP_Y[FB_MAX_WAYPOINTS] = {vr_waypoint_y_1, vr_waypoint_y_2, vr_waypoint_y_3, vr_waypoint_y_4, vr_waypoint_y_5, vr_waypoint_y_6, vr_waypoint_y_7, vr_waypoint_y_8};
static const fmi2ValueReference WP_THETA11[FB_MAX_WAYPOINTS] = {vr_waypoint_theta11_1, vr_waypoint_theta11_2, vr_waypoint_theta11_3, vr_waypoint_theta11_4, vr_waypoint_theta11_5, vr_waypoint_theta11_6, vr_waypoint_theta11_7, vr_waypoint_theta11_8};
static const fmi2ValueReference WP_THETA21[FB_MAX_WAYPOINTS] = {vr_waypoint_theta21_1, vr_waypoint_theta21_2, vr_waypoint_theta21_3, vr_waypoint_theta21_4, vr_waypoint_theta21_5, vr_waypoint_theta21_6, vr_waypoint_theta21_7, vr_waypoint_theta21_8};
static const char *const KIND_NAMES[4] = {"circle", "waypoints", "joint", "external"};

FbStatus read_path(const ModelInstance *m, int *kind_out, WaypointPath *path, char *why) {
    const double *r = m->data.real;
    const char *kind = m->data.string[vr_reference_kind - STRING_VR_OFFSET];
    int found = -1;
    for (int k = 0; k < 4; k++)
        if (strcmp(kind, KIND_NAMES[k]) == 0) found = k;
    if (found < 0) {
        format_message(why, MESSAGE_CAPACITY, MSG_REFERENCE_KIND, kind);
        return FB_MODEL_ERROR;
    }
    *kind_out = found;
    memset(path, 0, sizeof *path);
    if (found != KIND_WAYPOINTS && found != KIND_JOINT) return FB_OK;
    double n = r[vr_waypoint_count];
    if (!(isfinite(n) && n == floor(n) && 1.0 <= n && n <= FB_MAX_WAYPOINTS)) {
        format_message(why, MESSAGE_CAPACITY, MSG_WAYPOINT_COUNT, n, FB_MAX_WAYPOINTS, kind);
        return FB_MODEL_ERROR;
    }
    int joint = found == KIND_JOINT;
    double t[FB_MAX_WAYPOINTS], a[FB_MAX_WAYPOINTS], b[FB_MAX_WAYPOINTS];
    for (int k = 0; k < (int)n; k++) {
        t[k] = r[WP_T[k]];
        a[k] = r[joint ? WP_THETA11[k] : WP_X[k]];
        b[k] = r[joint ? WP_THETA21[k] : WP_Y[k]];
    }
    return fb_make_waypoints(path, (int)n, joint, t, a, b, why);
}
