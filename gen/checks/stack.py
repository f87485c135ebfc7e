"""The worst stack path through the controller step, from a target build's frames and call graph."""

from __future__ import annotations

from dataclasses import dataclass

from gen.checks.target import TargetBuild

#: The function whose worst stack path and instruction count are reported.
STEP = "clutch_ctrl_step"


@dataclass(frozen=True)
class StackPath:
    """The deepest call chain from a root: (function, frame bytes) per level, and the sum."""

    chain: tuple[tuple[str, int], ...]

    @property
    def bytes(self) -> int:
        return sum(b for _, b in self.chain)


def worst_stack_path(build: TargetBuild, root: str = STEP) -> StackPath:
    """The call chain from root with the largest sum of frames; raises on recursion or an unknown frame."""
    g = build.graph
    memo: dict[str, tuple[tuple[str, int], ...]] = {}

    def frame(node: str) -> int:
        if node in g.frames:
            return g.frames[node].bytes
        b = build.helper_frames.get(node)
        if b is None:
            raise ValueError(f"{build.target}: no stack figure for {node}")
        return b

    def visit(node: str, active: tuple[str, ...]) -> tuple[tuple[str, int], ...]:
        if node in active:
            raise ValueError(f"{build.target}: recursion through {' -> '.join((*active, node))}")
        if node not in memo:
            best: tuple[tuple[str, int], ...] = ()
            for callee in sorted(g.callees(node)):
                sub = visit(callee, (*active, node))
                if sum(b for _, b in sub) > sum(b for _, b in best):
                    best = sub
            memo[node] = ((node.split(":")[-1], frame(node)), *best)
        return memo[node]

    return StackPath(visit(root, ()))

