"""User-facing errors: one line, naming the file, the key and the expectation."""

from __future__ import annotations


class UserError(Exception):
    """A mistake in what the user gave us; the CLI prints it on one line and exits with 2."""

    def __init__(self, where: str, key: str, expected: str) -> None:
        self.where = where
        self.key = key
        self.expected = expected
        super().__init__(self.line())

    def line(self) -> str:
        """The single line printed on stderr."""
        key = f" {self.key}:" if self.key else ""
        return f"clutchgen: error: {self.where}:{key} {self.expected}"


class SolveError(Exception):
    """A grid point whose QP failed or whose solution failed verification (exit status 2)."""

    def __init__(self, gamma_e0: float, dgamma_c: float, reason: str) -> None:
        self.gamma_e0 = gamma_e0
        self.dgamma_c = dgamma_c
        self.reason = reason
        super().__init__(self.line())

    def line(self) -> str:
        """The single line printed on stderr."""
        return (
            f"clutchgen: error: grid point Gamma_e0 = {self.gamma_e0:g} N m, "
            f"dGamma_c = {self.dgamma_c:g} N m: {self.reason}"
        )


class ToolError(RuntimeError):
    """An external tool (compiler, analyser, fuzzer) failed on the generated C (exit status 1)."""


class ToolMissingError(ToolError):
    """An external tool (clang with libFuzzer, frama-c, llvm-cov, cppcheck's MISRA addon) is not installed
    (exit status 2)."""
