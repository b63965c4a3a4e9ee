/* OSQP build configuration of the native USVController (replaces the header OSQP's CMake or
 * codegen writes). OSQP is compiled from the sources the osqp Python package ships, in its
 * full (allocating) mode: each controller instance sets its solvers up once at initialisation
 * and afterwards only updates them in place (osqp_update_*), so two instances never share a
 * workspace. No printing, no SIGINT handler: a library inside a host must not print to stdout
 * nor take over the host's signals. Profiling (timing.c: a monotonic clock) is on for OSQP's
 * time_limit, as in the osqp package's own build. */
#ifndef OSQP_CONFIGURE_H
#define OSQP_CONFIGURE_H

#define OSQP_ALGEBRA_BUILTIN
#define OSQP_ENABLE_PROFILING

#endif
