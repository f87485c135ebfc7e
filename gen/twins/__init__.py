"""The generated C's twins: the bit-exact integer twin, the floating-point reference and the cffi
build of the C itself.
"""
