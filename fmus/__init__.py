"""The FMUs, by when their code runs: models/ (one declaration per model), runtime/ (inside a
Python FMU), c/ (the native FMUs' C sources), build/ (builders, generators, the ctypes binding)."""
