"""Visualisation: the room in 3D (meshcat), the episode explorer (ipywidgets) and plots (matplotlib).

- :mod:`mgvn.viz.meshcat_scene`: :class:`RoomView` (room, goals, animated episodes,
  per-cell maps), :func:`record_episode`, :func:`show` / :func:`show_static`;
- :mod:`mgvn.viz.server`: this kernel's meshcat server (loopback only, lazy, dies with the kernel);
- :mod:`mgvn.viz.explorer`: :func:`explore`, the episode explorer that works in the static book;
- :mod:`mgvn.viz.plots`: :func:`learning_curves`, :func:`top_down`, :func:`view_gallery`, :func:`claim_intervals`,
  :func:`fig8_transfer`.

Names are imported on first use, so ``import mgvn.viz`` loads neither meshcat,
ipywidgets nor matplotlib and starts nothing.
"""

from importlib import import_module

_EXPORTS = {
    "RoomView": "meshcat_scene", "record_episode": "meshcat_scene", "show": "meshcat_scene",
    "show_static": "meshcat_scene", "show_live": "meshcat_scene", "distance_map": "meshcat_scene",
    "success_map": "meshcat_scene", "AGENT_COLORS": "plots",
    "explore": "explorer", "episode_panel": "explorer", "rollout": "explorer", "top_down_image": "explorer",
    "learning_curves": "plots", "top_down": "plots", "view_gallery": "plots", "claim_intervals": "plots",
    "fig8_transfer": "plots",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
