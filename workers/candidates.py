"""Transitional alias: the grasp generator lives in :mod:`graspbandit.api.grasps`.

``random_grasp_plans`` is :func:`graspbandit.api.grasps.random_grasps` under its old
name, kept only until ``service/jobs.py`` and ``service/cli.py`` import the new
name (issue #13); nothing else uses it. Delete this module then.
"""

from graspbandit.api.grasps import random_grasps as random_grasp_plans

__all__ = ["random_grasp_plans"]
