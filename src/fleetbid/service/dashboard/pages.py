"""The dashboard's pages and assets: ``/`` (live fleet), ``/training`` (runs) and
``/dashboard/…`` (ES modules, CSS; all served from the package, nothing from the network)."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

STATIC = Path(__file__).parent / "static"

router = APIRouter(include_in_schema=False)


@router.get("/")
def index() -> FileResponse:
    return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})


@router.get("/training")
def training() -> FileResponse:
    return FileResponse(STATIC / "training.html", headers={"Cache-Control": "no-cache"})


def static_files() -> StaticFiles:
    return StaticFiles(directory=STATIC)
