"""What runs inside a pythonfmu FMU: the two FMU classes, their FMI guard (guard.py) and the
serialized state envelope (fmu_state.py). fmus/build/python.py packs them into each Python FMU's
package as runtime/ (beside models/ and, for the controller, the library as runtime/controller/:
FMUS), so they import one another relatively and nothing of fmus/build/."""
