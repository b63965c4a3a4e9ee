"""What runs inside a pythonfmu FMU: the two FMU classes, their FMI guard (guard.py) and the
serialized state envelope (fmu_state.py). fmus/build/python.py packs these files flat into
each Python FMU (FMUS), so they import one another relatively and nothing of fmus/build/."""
