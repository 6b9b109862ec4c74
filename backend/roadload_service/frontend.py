"""Serve the browser dashboard: ``/`` (the page), ``/static/…`` (its files), plotly.js.

The dashboard is plain HTML, CSS and ES modules in the ``roadload_frontend`` package (the
repository's ``frontend/roadload_frontend``); it talks to ``/api/v1`` like any client. Nothing
is fetched from the internet: plotly.js comes from the installed ``plotly`` Python package.
These routes are public, as static files are; every piece of data behind them goes through the
API, which enforces the roles.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

PLOTLY_PATH = "/static/vendor/plotly.min.js"
"""Where the page loads plotly.js from."""

# The page may load scripts, styles and data only from this origin. Plotly writes inline
# styles and exports PNGs through data:/blob: images, hence those allowances.
CONTENT_SECURITY_POLICY = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data: blob:; font-src 'self'; connect-src 'self'; object-src 'none'; "
    "base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)


def frontend_dir() -> Path:
    """Return the directory holding ``index.html`` and the dashboard's assets.

    Returns
    -------
    pathlib.Path
        The installed ``roadload_frontend`` package, or, in a source checkout whose editable
        install predates that package, ``frontend/roadload_frontend`` next to ``backend/``.

    Raises
    ------
    FileNotFoundError
        If neither holds an ``index.html``.
    """
    spec = importlib.util.find_spec("roadload_frontend")
    candidates: list[Path] = []
    if spec is not None and spec.submodule_search_locations:
        candidates.extend(Path(p) for p in spec.submodule_search_locations)
    candidates.append(Path(__file__).resolve().parents[2] / "frontend" / "roadload_frontend")
    for candidate in candidates:
        if (candidate / "index.html").is_file():
            return candidate
    raise FileNotFoundError("the dashboard's files (roadload_frontend/index.html) are missing")


def plotly_js() -> Path:
    """Return the path of ``plotly.min.js`` inside the installed ``plotly`` package.

    Raises
    ------
    FileNotFoundError
        If the package has no bundled plotly.js.
    """
    spec = importlib.util.find_spec("plotly")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("the plotly package is not installed")
    path = Path(next(iter(spec.submodule_search_locations))) / "package_data" / "plotly.min.js"
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing")
    return path


def mount_frontend(app: FastAPI) -> None:
    """Add the dashboard's routes to ``app``: ``GET /``, plotly.js, and ``/static``.

    Parameters
    ----------
    app : fastapi.FastAPI
        The application, with its API routers already included (the static mount must not
        shadow them).
    """
    root = frontend_dir()
    index = root / "index.html"
    plotly = plotly_js()
    headers = {"Content-Security-Policy": CONTENT_SECURITY_POLICY, "Cache-Control": "no-cache"}

    @app.get("/", include_in_schema=False)
    def dashboard() -> FileResponse:
        return FileResponse(index, media_type="text/html; charset=utf-8", headers=headers)

    # Registered before the /static mount, which would otherwise answer for this path.
    @app.get(PLOTLY_PATH, include_in_schema=False)
    def plotly_bundle() -> FileResponse:
        # 4.8 MB that changes only with the plotly package: let the browser keep it a day.
        return FileResponse(
            plotly,
            media_type="text/javascript; charset=utf-8",
            headers={"Cache-Control": "public, max-age=86400"},
        )

    app.mount("/static", StaticFiles(directory=root / "static"), name="frontend")
