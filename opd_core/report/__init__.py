"""The error-against-run-time report (``python -m opd_core report``).

See :mod:`opd_core.report.run` for what it measures, :mod:`opd_core.report.grid` for the sweep
and :mod:`opd_core.report.extend` for how it goes on when no swept setting is within the
tolerance.
"""

from .run import ReportResult, ReportSettings, format_table, run_report

__all__ = ["ReportSettings", "ReportResult", "run_report", "format_table"]
