"""Errors of the data layer: each names what is wrong and where."""


class DatasetError(Exception):
    """A dataroot or version that cannot be opened, or a token or scene that is not there."""


class DataFileError(DatasetError):
    """A sensor file (image, LiDAR sweep) that is missing or damaged; other frames stay usable."""
