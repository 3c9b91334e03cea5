"""nuScenes data through the official devkit: frames, ego motion, and the way to the demo dataset.

Importing it loads neither a UI library nor the demo generator: `demo_dataroot` imports the
generator only when called.
"""
from openemma.data.dataset import CAMERA, LIDAR, Dataset, SceneInfo, open_dataset
from openemma.data.ego_motion import EgoMotion, ego_motion_at
from openemma.data.errors import DataFileError, DatasetError
from openemma.data.frame import Box3D, Frame, LidarSweep

__all__ = ["CAMERA", "LIDAR", "Box3D", "DataFileError", "Dataset", "DatasetError", "EgoMotion", "Frame",
           "LidarSweep", "SceneInfo", "demo_dataroot", "ego_motion_at", "open_dataset"]


def demo_dataroot() -> str:
    """Path of the bundled synthetic dataset (nuScenes v1.0-mini format), generated on first use."""
    from openemma.demo import demo_dataroot as build
    return build()
