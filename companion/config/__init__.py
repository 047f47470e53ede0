"""The configuration: a typed, validated tree (``schema``) and its YAML loader (``loader``).

Importing this package gives the schema only, so that the layers below the application can take
a :class:`Config` without importing a YAML parser.
"""

from companion.config.schema import (
    AreaConfig,
    BeaconConfig,
    Config,
    DensityConfig,
    EstimatorConfig,
    LinkConfig,
    MeasurementConfig,
    MissionConfig,
    Obstacle,
    PlannerConfig,
    RssConfig,
    SigningConfig,
    SimConfig,
    SolverConfig,
    TerminationConfig,
    VehicleConfig,
    WeightsConfig,
    as_dict,
    config_from_dict,
    replace_path,
)

__all__ = [
    "AreaConfig", "BeaconConfig", "Config", "DensityConfig", "EstimatorConfig", "LinkConfig",
    "MeasurementConfig", "MissionConfig", "Obstacle", "PlannerConfig", "RssConfig", "SigningConfig",
    "SimConfig", "SolverConfig", "TerminationConfig", "VehicleConfig", "WeightsConfig", "as_dict",
    "config_from_dict", "replace_path",
]
