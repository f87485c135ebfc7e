"""Shared test helpers: firmware fixtures, tool lookup, the paper's figures, a pseudo-terminal runner."""
