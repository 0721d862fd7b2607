"""Build the plant and controller FMUs (FMI 2.0 co-simulation, pythonfmu 0.7.0): ``build_fmus``.

Per FMU, one module per step:

1. ``sources``: the modules of flexarm and flexarm_fmu the slave imports, and their hash;
2. ``staging``: the resources laid out under names unique to the FMU's role and sources, with the build
   configuration as data (``resources/build.json``) and the sources verbatim;
3. ``trajectories`` (controller): the stage-1 trajectory, computed once per arm and circle and cached, or a
   given file, as ``resources/trajectory.npz``, and the payload family's other members as
   ``resources/payload_family.npz``;
4. ``numba_cache``: the kernels compiled by running the staged slave (``flexarm_fmu.warmup``), shipped;
5. pythonfmu's build, then ``model_description`` (units, dependencies, InitialUnknowns from the interface
   table), ``documentation``, ``shim`` (the libpython shim as ``binaries/linux64/<id>.so``, pythonfmu's
   binary renamed ``<id>.pythonfmu.so``; binaries only for ``PLATFORMS``) and ``archive`` (GUID from the
   content, reproducible zip);
6. with ``portable``: ``aot`` (the kernels compiled ahead of time, so that the FMU needs no numba) and
   ``portable`` (the FMU's own Python and the proxy that runs it out of the host's process).
"""

# The builder is imported with this package: an FMU run in this process first would put its vendored pythonfmu
# (without the builder's binaries) on sys.path, and a builder imported from there builds FMUs without binaries.
from .pipeline import PLANT_GEOMETRY, PLATFORMS, STEP_SIZE, build_all, build_fmus

__all__ = ["build_fmus", "build_all", "STEP_SIZE", "PLANT_GEOMETRY", "PLATFORMS"]
