"""Fixtures of the dashboard tests, defined in :mod:`dashboard_support`."""

from dashboard_support import browser, demo, page, phone, runs_dir

__all__ = ["browser", "demo", "page", "phone", "runs_dir"]
