#include "polish.h"

OSQPInt polish(OSQPSolver *solver) {
    (void)solver;
    return 1;
}
