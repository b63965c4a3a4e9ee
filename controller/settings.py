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


def settings_of(cls, config):
    """An instance of the settings dataclass `cls`: each field the `config` attribute of its name
    (a settings field is a configuration parameter: the C side generates its struct from them)."""
    names = [f.name for f in dataclasses.fields(cls)]
    missing = [n for n in names if not hasattr(config, n)]
    if missing:
        raise TypeError(f"{cls.__name__} has {', '.join(missing)}, which {type(config).__name__} does not hold: a "
                        "settings field is a configuration parameter of the same name")
    return cls(**{n: getattr(config, n) for n in names})
