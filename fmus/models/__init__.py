"""The declarations of the models: every variable of an FMU, from which its code and docs are generated."""
