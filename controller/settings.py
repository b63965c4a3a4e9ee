"""A component's settings from the controller's configuration, picked by name.

Each component of the controller owns a frozen dataclass of the settings it reads (`MPCSettings`
in mpc.py, `ObserverSettings`, `WaveSettings`, `TerminalSettings`, `SwaySettings`,
`TransitionSettings`), its fields named as the `ControllerConfig` fields they come from, and
its constructor takes that object plus the run-time values (the sample time, the initial state).
`settings_of` builds one from a config. The C controller's settings structs and their fillers
are generated from the same dataclasses (fmus/build/controller_settings.py), so a new parameter is its
field in ControllerConfig, its field in one settings class and its use in that component's Python
and C code.
"""
from __future__ import annotations

import dataclasses


def settings_of(cls, config, **derived):
    """An instance of the settings dataclass `cls`: each field the `config` attribute of its name,
    or the value in `derived` for a field the config does not hold."""
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(derived) - set(names))
    if unknown:
        raise TypeError(f"{cls.__name__} has no field {', '.join(unknown)}; its fields: {', '.join(names)}")
    shadowed = sorted(n for n in derived if hasattr(config, n))
    if shadowed:
        raise TypeError(f"{', '.join(shadowed)} of {cls.__name__} come from the config; do not pass them")
    missing = [n for n in names if n not in derived and not hasattr(config, n)]
    if missing:
        raise TypeError(f"{cls.__name__} needs {', '.join(missing)}, which {type(config).__name__} does not "
                        "hold; pass them by keyword")
    return cls(**{n: derived[n] if n in derived else getattr(config, n) for n in names})
