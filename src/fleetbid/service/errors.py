"""Errors the handlers raise; the app maps them to HTTP status codes (404, 409, 422)."""

from __future__ import annotations


class ServiceError(Exception):
    status_code = 400

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class NotFound(ServiceError):
    status_code = 404


class Conflict(ServiceError):
    status_code = 409


class Invalid(ServiceError):
    """Bad input: 422 naming the field, in FastAPI's own shape (``loc``, ``msg``, ``type``)."""

    status_code = 422

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.reason = message

    def detail(self) -> list[dict[str, object]]:
        return [
            {"loc": ["body", *self.field.split(".")], "msg": self.reason, "type": "value_error"}
        ]
