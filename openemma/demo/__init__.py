"""The bundled synthetic demo dataset: four nuScenes-format scenes made from a seed.

`demo_dataroot()` returns a dataroot that `open_dataset` (and the nuScenes devkit) loads, building
it into the user cache on first use; `generate(dataroot, seed)` writes one anywhere.
See `scenarios` for what the scenes show, `camera` and `lidar` for how the sensors see them.
"""
from openemma.demo.build import DEMO_SEED, VERSION, generate
from openemma.demo.cache import demo_dataroot

__all__ = ["DEMO_SEED", "VERSION", "demo_dataroot", "generate"]
