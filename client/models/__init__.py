"""The wire models, re-exported from :mod:`graspbandit.api.models` (their home).

Kept so ``from graspbandit.client.models import ...`` keeps working; new code
imports :mod:`graspbandit.api` (the service) or :mod:`graspbandit.client` (users).
A package rather than ``client/models.py``, so git sees that file renamed to
``api/models.py`` and carries other branches' edits of it there.
"""

from graspbandit.api.models import *  # noqa: F403
from graspbandit.api.models import __all__ as __all__
