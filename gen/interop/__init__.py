"""Where automotive tools meet the generated controller: the FMI 2.0 co-simulation FMU and ASAM MDF4 logs.

* :mod:`gen.interop.fmu` packs the generated C, unchanged, with a wrapper rendered from
  interface.json into a co-simulation FMU (sources and a linux64 binary);
* :mod:`gen.interop.mdf` writes a simulated launch as MDF4, one channel group per rate;
* :mod:`gen.interop.replay` feeds a recorded launch's controller inputs through the generated C.
"""
