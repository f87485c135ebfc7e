"""Checks of a generated firmware folder: target builds, static analysis, cost, fuzzing, range
probing, proof and the distribution tarball.
"""
