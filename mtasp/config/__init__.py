"""Typed, frozen, validated configuration.

``base`` holds the generic machinery (``from_dict``, ``--set`` overrides, ``to_dict``,
field docs, read tracking); ``algorithm`` the MT-ASP settings.
"""

from mtasp.config.algorithm import (
    BufferConfig,
    CurriculumConfig,
    MTASPConfig,
    NetworkConfig,
    SimulationConfig,
    TD3Config,
)
from mtasp.config.base import (
    ConfigBase,
    ConfigError,
    ReadTracker,
    apply_overrides,
    field_docs,
    from_dict,
    leaf_paths,
    load_config,
    parse_override,
    read_file,
    save_config,
    to_dict,
    unwrap,
)

__all__ = [
    "BufferConfig", "ConfigBase", "ConfigError", "CurriculumConfig", "MTASPConfig", "NetworkConfig",
    "ReadTracker", "SimulationConfig", "TD3Config", "apply_overrides", "field_docs", "from_dict",
    "leaf_paths", "load_config", "parse_override", "read_file", "save_config", "to_dict", "unwrap",
]
