"""The campaign report: ``write_report(campaign, out_dir)`` -> ``out_dir/index.html``.

One self-contained HTML page (inline CSS, no scripts, no external resources) with its figures
as PNG files beside it, referenced by relative path, and every table as a CSV file in the
same directory.  See :mod:`doe_straw.report.html` for the contents and where each number
comes from, and :mod:`doe_straw.report.figures` for the figures.

Example
-------
>>> from doe_straw.report import write_report
>>> write_report("examples/rice_straw_mock.yaml", "report/")     # doctest: +SKIP
PosixPath('report/index.html')
"""

from .html import ReportData, StepData, build_report, fmt, load_report_data, unit_of, write_report

__all__ = ["write_report", "load_report_data", "build_report", "ReportData", "StepData", "fmt", "unit_of"]
