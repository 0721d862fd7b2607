"""The FMU side of flexarm-fmu: what the build copies into each FMU's resources.

``interface`` (the signal table of both FMUs), ``glue`` (the FMI 2.0 glue both slaves share, and the hooks a
slave implements), ``plant_slave`` and ``controller_slave`` (the two FMI 2.0 slaves), ``fmi3_slave`` (the FMI 3.0
adapter around either), ``state_format`` (the serialised FMU state), ``runtime``, ``fmi2_entry`` and
``fmi3_entry`` (start-up inside an FMU), ``warmup`` (the build's numba warm-up) and ``shim/`` (the C sources of
the libpython shim and of the portable FMUs' proxy, the FMI 2.0 and 3.0 headers in ``shim/fmi/``).

Importing this package imports nothing else: inside an FMU it is loaded before numpy is importable.
"""
