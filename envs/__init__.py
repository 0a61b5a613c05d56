"""Demonstration data and the gymnasium environments that stream it.

``import envs`` registers two Gymnasium environments (see ``docs/environments.md``):

- ``aog/TaskStream-v0``: any task file and source (a synthetic subject or a recorded dataset);
- ``aog/CardMaking-v0``: the bundled card-making task with the default synthetic subject.
"""

from pathlib import Path

from .episode import Episode, EpisodeError

__all__ = ["CARD_TASK", "ENV_IDS", "TASKS_DIR", "Episode", "EpisodeError"]


def _tasks_dir() -> Path:
    """The bundled task files: the checkout's top-level ``tasks/``, which a wheel installs as ``envs/tasks/``."""
    here = Path(__file__).resolve().parent
    installed = here / "tasks"
    return installed if installed.is_dir() else here.parent / "tasks"


#: The folder of the bundled tasks (``card_making.aog`` and its synthetic layout).
TASKS_DIR = _tasks_dir()
CARD_TASK = TASKS_DIR / "card_making.aog"
ENV_IDS = ("aog/TaskStream-v0", "aog/CardMaking-v0")


def _register() -> None:
    import gymnasium

    registered = gymnasium.envs.registry
    if "aog/TaskStream-v0" not in registered:
        gymnasium.register(id="aog/TaskStream-v0", entry_point="envs.stream:TaskStreamEnv")
    if "aog/CardMaking-v0" not in registered:
        # The default subject is the one envs.synthetic.DEFAULT_SUBJECT names (TaskStreamEnv's default source).
        gymnasium.register(id="aog/CardMaking-v0", entry_point="envs.stream:TaskStreamEnv", kwargs={"task": str(CARD_TASK)})


_register()
