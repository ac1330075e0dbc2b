"""The one bad-input error of fleetbid.

Raised wherever a configuration, a scenario, a file or an option is wrong; the CLI turns it into
exit status 2 with one line, the service into HTTP 422 or a refused start.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """Bad configuration or scenario; the message names the field and the reason."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason
