"""Checks of a generated firmware folder, one concern a module.

ECU hand-off: :mod:`~gen.checks.target` (cross builds, sizes, symbols),
:mod:`~gen.checks.stack` (worst stack path), :mod:`~gen.checks.static` (MISRA,
deviations, clang --analyze), :mod:`~gen.checks.cost` (callgrind),
:mod:`~gen.checks.ecu_report` (`clutchgen check`, the README block),
:mod:`~gen.checks.dist` (`clutchgen dist`). Robustness: :mod:`~gen.checks.harness`
(harness builds and header), :mod:`~gen.checks.fuzz` (`clutchgen fuzz`),
:mod:`~gen.checks.replay` and :mod:`~gen.checks.ranges` (the corpus through the
twin), :mod:`~gen.checks.coverage`, :mod:`~gen.checks.prove` (`clutchgen prove`).
:mod:`~gen.checks.tools` finds the external tools; running and compiling them is
:mod:`gen.codegen.toolchain`'s.
"""
