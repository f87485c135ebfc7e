"""Vehicle configuration: the schema of a vehicle file and its validated, typed form.

Stage 1 of the pipeline. :mod:`gen.config.schema` holds :data:`SCHEMA`, the one
table of every section and key; :mod:`gen.config.vehicle` reads a TOML file,
validates it against that table and builds a frozen :class:`Vehicle` whose sections are the
typed dataclasses of :mod:`gen.config.sections`.
"""

from gen.config.schema import (
    README_TABLE_BEGIN,
    README_TABLE_END,
    SCHEMA,
    Key,
    schema_markdown,
    with_schema_table,
)
from gen.config.sections import (
    SECTION_TYPES,
    Axis,
    Can,
    Controller,
    DrivelineParams,
    FixedPoint,
    Grid,
    Launch,
    Observer,
    Optimal,
    Plant,
    Stabiliser,
    Standard,
    Vehicle,
)
from gen.config.vehicle import (
    J_V_TOLERANCE,
    MAX_GRID_POINTS,
    MAX_HORIZON_STEPS,
    MAX_PLANT_STEP,
    MAX_SPEED,
    MAX_TABLE_SAMPLES,
    MAX_TORQUE,
    default_vehicle_path,
    load_vehicle,
    vehicle_from_dict,
    with_overrides,
)

__all__ = [
    "J_V_TOLERANCE",
    "MAX_GRID_POINTS",
    "MAX_HORIZON_STEPS",
    "MAX_PLANT_STEP",
    "MAX_SPEED",
    "MAX_TABLE_SAMPLES",
    "MAX_TORQUE",
    "README_TABLE_BEGIN",
    "README_TABLE_END",
    "SCHEMA",
    "SECTION_TYPES",
    "Axis",
    "Can",
    "Controller",
    "DrivelineParams",
    "FixedPoint",
    "Grid",
    "Key",
    "Launch",
    "Observer",
    "Optimal",
    "Plant",
    "Stabiliser",
    "Standard",
    "Vehicle",
    "default_vehicle_path",
    "load_vehicle",
    "schema_markdown",
    "vehicle_from_dict",
    "with_overrides",
    "with_schema_table",
]
