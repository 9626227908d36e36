"""From point clouds to maps: segmentation, the 2.5-D elevation map, network inputs."""

from riskcvar.mapping.elevation import ElevationConfig, ElevationMap
from riskcvar.mapping.features import FeatureConfig, bev_features, voxel_grid
from riskcvar.mapping.pipeline import MappingConfig, MapProducts, build_map
from riskcvar.mapping.segmentation import (
    CEILING,
    CLASS_NAMES,
    GROUND,
    OBSTACLE,
    ObstaclePoints,
    Segmentation,
    SegmentationConfig,
)

__all__ = [
    "CEILING",
    "CLASS_NAMES",
    "GROUND",
    "OBSTACLE",
    "ElevationConfig",
    "ElevationMap",
    "FeatureConfig",
    "MapProducts",
    "MappingConfig",
    "ObstaclePoints",
    "Segmentation",
    "SegmentationConfig",
    "bev_features",
    "build_map",
    "voxel_grid",
]
