"""A scene and its runs written for the viewers driving researchers already use: rerun (.rrd) and Foxglove
(.mcap). Both read the same `SceneExport` (keyframes, runs, colours), so the two files hold the same content.

rerun-sdk, mcap and foxglove-sdk are the `export` extra; each writer imports its library when it runs.
"""
from openemma.export.scene_export import ExportRun, SceneExport, export_runs, gather_scene

__all__ = ["ExportRun", "SceneExport", "export_runs", "gather_scene"]
