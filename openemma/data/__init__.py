"""nuScenes data through the official devkit: frames, ego motion, the synthetic demo dataset."""
from .dataset import CAMERA, LIDAR, Dataset, SceneInfo, open_dataset
from .ego_motion import EgoMotion, ego_motion_at
from .errors import DataFileError, DatasetError
from .frame import Box3D, Frame, LidarSweep
from .synthetic import demo_dataroot

__all__ = ["CAMERA", "LIDAR", "Box3D", "DataFileError", "Dataset", "DatasetError", "EgoMotion", "Frame",
           "LidarSweep", "SceneInfo", "demo_dataroot", "ego_motion_at", "open_dataset"]
