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


class ToolError(Exception):
    """An external tool missing or failing: a compiler, analyser or fuzzer on the generated C (a check that
    failed, exit status 1) or a tool the generator itself runs, the clang-format of its wheel (exit status 2).

    ``problem`` may end with the tool's own output on further lines; ``tool`` names it when the problem
    does not."""

    def __init__(self, problem: str, tool: str = "", status: int = 1) -> None:
        self.tool = tool
        self.problem = problem
        self.status = status
        super().__init__(self.line())

    def line(self) -> str:
        """What is printed on stderr: one line, and a failing tool's output below it if it has any."""
        return f"clutchgen: error: {self.tool + ': ' if self.tool else ''}{self.problem}"


class ToolMissingError(ToolError):
    """An external tool (clang with libFuzzer, frama-c, llvm-cov, cppcheck's MISRA addon) is not installed
    (exit status 2)."""

    def __init__(self, problem: str, tool: str = "") -> None:
        super().__init__(problem, tool, status=2)
