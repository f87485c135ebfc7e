"""Offline stage: the driveline model, the optimal-engagement QPs, the table sweep and the
controller design (floating point, SI units).
"""
