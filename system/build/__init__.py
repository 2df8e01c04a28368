"""Builds the project's artefacts into ``dist/``; nothing here runs a simulation.

Modules
-------
registry    the builders by name: ``build_all``, ``build_detector``, ``ensure_fmus`` (what
            ``python build_fmu.py`` and ``feekf build`` run)
models      the specifications of the models: the plant and the native detector (C), the
            pythonfmu detector's model description
codegen     the FMU code generator: a C model's table -> variables.c, modelDescription.xml,
            compiled and zipped
python_fmu  the pythonfmu build of the detector (FeekfDetector.fmu) from feekf_fmu/
shim        the C shim that makes that FMU load libpython itself
units       the units of every FMU variable, with their SI base-unit exponents

The package imports nothing itself: ``from system.build.registry import build_all``.
"""
