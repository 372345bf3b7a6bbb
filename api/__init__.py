"""The neutral package of API v1: what the server and the client agree on.

* :mod:`graspbandit.api.models` — the wire models (pydantic), one per request and
  response body.
* :mod:`graspbandit.api.grasps` — :func:`random_grasps`, the drawing rule behind a
  job's ``generate`` field, so a client can draw the server's plans itself.

It imports nothing else of graspbandit and needs only pydantic and numpy, so the
bare install (``pip install graspbandit[client]``) ships it; the server
(``graspbandit.service``), the core (``graspbandit.workers``) and the client
(``graspbandit.client``) all import it.
"""

from graspbandit.api.grasps import random_grasps
from graspbandit.api.models import *  # noqa: F403 - the models are this package's API
from graspbandit.api.models import __all__ as _models

__all__ = [*_models, "random_grasps"]
