"""The report layer: :mod:`.tables`, :mod:`.figures` and their assembly in :mod:`.build`."""

from icrl_bench.report.build import build_report

__all__ = ["build_report"]
