"""Package data of clutchgen: the jinja2 templates and the C harnesses (installed as ``gen.templates``).

``c/`` renders the firmware's C, ``docs/`` the hand-off documents and the A2L,
``harness/`` the host-only drivers and harnesses the checks compile around a
generated folder; ``_macros.j2`` holds what they share.
"""
