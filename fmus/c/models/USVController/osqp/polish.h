/* OSQP's solution polishing, which osqp_api.c calls in its full (allocating) mode. The osqp
 * Python package ships OSQP's sources without polish.c; the native controller never polishes
 * (MPCSettings.osqp_settings in controller/mpc.py: polishing False, set in mpc.c), so this one only refuses. */
#ifndef USVC_POLISH_H
#define USVC_POLISH_H

#include "osqp_api_types.h"

/* Always fails (returns 1): polishing is not available in this build. */
OSQPInt polish(OSQPSolver *solver);

#endif
