"""Code generation: fixed-point formats, quantised tables, the one typed description (spec) and its
rendering to C, JSON, A2L and documents.
"""
