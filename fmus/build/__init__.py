"""The build, run at build time or by the tests (nothing here runs inside an FMU): python.py
builds the Python FMUs with pythonfmu, native.py the native ones with the C compiler, from the
declarations of fmus/models/ and the C sources of fmus/c/; the generators (controller_table.py,
controller_settings.py, parameter_tables.py, spec.py, generate.py) and the native controller's
ctypes binding (controller_core.py) for the tests and benchmarks."""
