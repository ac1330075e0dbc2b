"""The dashboard's pages and assets: ``/`` (live fleet), ``/training`` (runs) and
``/dashboard/…`` (ES modules, CSS; all served from the package, nothing from the network), and
``/dashboard/palette.json``: the colours of :mod:`fleetbid.contracts.palette`, which
``common.js`` turns into the CSS variables the map and the legends use."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from fleetbid.contracts.palette import palette_json
from fleetbid.service.auth import PUBLIC_RULE

STATIC = Path(__file__).parent / "static"

router = APIRouter(include_in_schema=False)


@router.get("/", dependencies=[PUBLIC_RULE])
def index() -> FileResponse:
    return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})


@router.get("/training", dependencies=[PUBLIC_RULE])
def training() -> FileResponse:
    return FileResponse(STATIC / "training.html", headers={"Cache-Control": "no-cache"})


@router.get("/dashboard/palette.json", dependencies=[PUBLIC_RULE])
def palette() -> JSONResponse:
    """The project's one palette (dispatchers, abilities, task states), hex colours."""
    return JSONResponse(palette_json(), headers={"Cache-Control": "no-cache"})


def static_files() -> StaticFiles:
    return StaticFiles(directory=STATIC)
