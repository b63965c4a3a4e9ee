"""Native (C) FMUs: a generic FMI 2.0 / 3.0 layer (fmi/) and one model per directory (models/).

`fmus.native.spec` describes a model's variables in Python; `fmus.native.generate` turns
that description into the C variable table and the model descriptions; `fmus.native_build`
compiles and packs the FMUs.
"""
