"""The world: procedural rooms, their first-person views, and the graph of views."""

from .graph import (ACTION_NAMES, MOVE_FORWARD, ROTATE_LEFT, ROTATE_RIGHT, SceneGraph, build_graph,
                    load_scene)
from .render import render_view
from .spec import CATEGORIES, TARGET_STATES, SceneSpec, generate_scene

__all__ = ["ACTION_NAMES", "MOVE_FORWARD", "ROTATE_LEFT", "ROTATE_RIGHT", "SceneGraph", "build_graph",
           "load_scene", "render_view", "CATEGORIES", "TARGET_STATES", "SceneSpec", "generate_scene",
           "load_ai2thor_dump"]


def load_ai2thor_dump(*args, **kwargs):
    """Load a Zhu et al. AI2-THOR HDF5 scene dump; see :func:`mgvn.scenes.ai2thor.load_ai2thor_dump`."""
    from .ai2thor import load_ai2thor_dump as _load

    return _load(*args, **kwargs)
