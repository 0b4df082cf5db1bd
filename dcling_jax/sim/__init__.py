"""dcling_jax.sim: MuJoCo scenes, robot and cameras, expert demonstrations, dataset generation, episodes.

Rendering uses headless EGL unless the environment already chose a backend (`MUJOCO_GL=osmesa` works too);
the variable must be set before `mujoco` is first imported, which is why it is set here.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

REFERENCE_CONTROLLERS = {  # the reference rows of a closed-loop table: name -> (`episodes.ExpertController`'s knows, the row)
    "expert": ("demonstrator", "the expert that records the demonstrations (upper bound)"),
    "route": ("map", "the same expert blind to what the map lacks, along the mapped route (lower bound)"),
}
