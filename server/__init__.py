"""The Mirror Touch inference server (FastAPI): REST prediction, video jobs,
the reflex simulator and a live stream over a WebSocket.

Start it with ``mtnet serve``; build the app in code with
:func:`server.app.create_app`. The library ``mtnet`` never imports this package.
"""

from server.settings import Settings

__all__ = ["Settings", "create_app"]


def create_app(settings: Settings | None = None):
    from server.app import create_app as _create

    return _create(settings)
