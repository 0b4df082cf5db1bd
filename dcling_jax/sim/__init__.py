"""dcling_jax.sim: MuJoCo scenes, robot and cameras, expert demonstrations, dataset generation, episodes.

Rendering uses headless EGL unless the environment already chose a backend (`MUJOCO_GL=osmesa` works too);
the variable must be set before `mujoco` is first imported, which is why it is set here.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
