"""The native models' specs: <model>.py (the model identifier in lower case) defines
`MODEL = ModelSpec(...)`, and may define `extra_sources()` and THIRD_PARTY, for the C sources
in fmus/c/models/<Model>/ (fmus/build/native.py)."""
