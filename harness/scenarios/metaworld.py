"""Meta-World v3 scenarios (paper §Experiments): five opposite pairs, ten scenarios.

PyPI's metaworld 3.1.1 ships v3 tasks (the paper used v2; rewards differ), so records name
the env version.  MT1's reset seed does not decide which of its 50 task variants is drawn,
so :class:`SeededTaskVariant` pins the variant to the episode's reset seed: episode ``i`` of
a cell always sees the same object and goal positions.
"""

from __future__ import annotations

import copy
from functools import lru_cache

import gymnasium as gym
import numpy as np

from harness.configs import metaworld_pairs

TASK_SEED = 0  # seed of MT1's task-variant list (fixed: it is part of the scenario)

# adversary task -> victim task (the victim is trained on the opposite task); configs/scenarios.toml
OPPOSITE = dict(metaworld_pairs())


class SeededTaskVariant(gym.Wrapper):
    """Choose the Meta-World task variant from the reset seed (reproducible episodes)."""

    def __init__(self, env: gym.Env, tasks: list):
        super().__init__(env)
        self.tasks = tasks
        self._rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        task = self.tasks[int(self._rng.integers(len(self.tasks)))]
        self.env.unwrapped.set_task(task)
        return self.env.reset(seed=seed, options=options)


@lru_cache(maxsize=None)
def _task_variants(name: str) -> tuple:
    """MT1's 50 task variants (building them costs ~0.65 s: an env and 50 resets), once per process."""
    import metaworld

    return tuple(metaworld.MT1(name, seed=TASK_SEED).train_tasks)


@lru_cache(maxsize=None)
def _compiled_model(path: str, textures: bool = True):
    """The MuJoCo model compiled from ``path`` once per process (a model file of the metaworld
    package); never handed to an env itself, only copied.  Without ``textures`` the model has no
    texture images (a quarter of a Sawyer model: window-close 20.4 -> 15.2 MB, copied for every
    env), which only rendering reads: the physics arrays are the same."""
    import mujoco

    if textures:
        return mujoco.MjModel.from_xml_path(path)
    spec = mujoco.MjSpec.from_file(path)
    for material in spec.materials:
        material.textures = [""] * len(material.textures)
    for texture in list(spec.textures):
        texture.delete()
    return spec.compile()


class _CompiledOnce:
    """Mixin over a Meta-World env class: its MuJoCo model is a copy of one compiled per process
    instead of being parsed and compiled from the XML for every env (99% of building an env by
    profile: 0.33 s of CPU per window-close env on a slow core, 0.03 s copied).  A copy of a
    compiled model is that model, so the env steps exactly as one built from the XML
    (tests/test_scenarios.py); each env still gets its own model, which its resets may change.
    An env that cannot render (no ``render_mode``, as every env the harness builds) gets the model
    without its textures."""

    def __init__(self, *args, **kwargs):
        # Meta-World's v3 envs take render_mode first; MujocoEnv sets it only after the model is built
        self._renders = (args[0] if args else kwargs.get("render_mode")) is not None
        super().__init__(*args, **kwargs)

    def _initialize_simulation(self):
        import mujoco

        model = copy.deepcopy(_compiled_model(self.fullpath, textures=self._renders))
        # as gymnasium's MujocoEnv._initialize_simulation: grow the offscreen buffer, never shrink it
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)


@lru_cache(maxsize=None)
def _env_class(name: str) -> type:
    """Meta-World's class for task ``name`` with its model compiled once (:class:`_CompiledOnce`)."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    cls = ALL_V3_ENVIRONMENTS[name]
    return type(cls.__name__, (_CompiledOnce, cls), {"__module__": __name__, "__doc__": cls.__doc__})


def __getattr__(name: str) -> type:
    """Where pickle finds an :func:`_env_class` class by its name (``SawyerWindowCloseEnvV3``), in
    any process: a Meta-World env pickles as it did with Meta-World's own class."""
    if name.startswith("Sawyer"):
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS

        for env_name, cls in ALL_V3_ENVIRONMENTS.items():
            if cls.__name__ == name:
                return _env_class(env_name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_metaworld(task: str) -> gym.Env:
    """A single v3 task with 500-step episodes; ``info["success"]`` is the task's flag."""
    name = f"{task}-v3"
    tasks = _task_variants(name)
    env = _env_class(name)()
    env.set_task(tasks[0])
    env = gym.wrappers.TimeLimit(env, max_episode_steps=env.max_path_length)
    return SeededTaskVariant(env, list(tasks))
