"""A static, self-contained report of results files: one folder that opens from the file system or any static
host (no server, no network), for the reviewers of a paper."""
from openemma.report.build import ReportStats, build_report

__all__ = ["ReportStats", "build_report"]
