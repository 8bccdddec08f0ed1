"""Cameras, datasets (NeRF-synthetic layout + ground truth) and light descriptions."""
from .cameras import Camera, look_at, orbit_cameras, sphere_cameras  # noqa: F401
from .dataset import (  # noqa: F401
    Dataset, DatasetConfig, DatasetError, dataset_matches, default_scene, load_dataset, make_dataset,
    read_image, write_rgba_png,
)
from .parsers import LAYOUTS, detect_layout, parse_color  # noqa: F401
from .exr import read_exr, write_exr  # noqa: F401
from .lights import light_to_mitsuba, read_lights, scene_lights, write_lights  # noqa: F401
from .groundtruth import ViewRenderer, load_scene, material_table, render_gt  # noqa: F401
